"""Training driven by experiment files: SFT and GRPO with LoRA (TRL + peft), the tiny model, plots."""


def train_sft(*args, **kwargs):
    from toolkit.train.sft import train_sft as run
    return run(*args, **kwargs)


def train_grpo(*args, **kwargs):
    from toolkit.train.grpo import train_grpo as run
    return run(*args, **kwargs)


__all__ = ["train_sft", "train_grpo"]
