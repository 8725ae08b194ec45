"""`toolkit train sft EXPERIMENT`: TRL's SFTTrainer with a peft LoRA adapter.

The loss is on the completion only (TRL's default for prompt/completion data). After training
the validation action accuracy is measured and written to metrics.json with the dataset card's
determinability ceiling.
"""

from __future__ import annotations

import os
from typing import Any

from toolkit.train import common
from toolkit.train.run import evaluate_run, finish, prepare


def train_sft(experiment: str | os.PathLike, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    from trl import SFTConfig, SFTTrainer

    run = prepare(experiment, overrides, "sft", SFTConfig,
                  roles={"prompt": ("dataset",), "completion": ("dataset",)})
    trainer = SFTTrainer(model=run.model, args=run.config, train_dataset=run.train,
                         eval_dataset=run.eval if run.config.eval_strategy != "no" else None,
                         processing_class=run.tokenizer, peft_config=run.lora)
    trainer.train(resume_from_checkpoint=common.last_checkpoint(run.loaded))
    finish(run, trainer)
    return evaluate_run(run, trainer)
