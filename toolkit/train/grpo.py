"""`toolkit train grpo EXPERIMENT`: TRL's GRPOTrainer with the compiled reward spec and LoRA.

Each reward component is one reward function (TRL logs `rewards/<name>/mean`), and the
components' weights are GRPOConfig.reward_weights. Generation, scaling out (accelerate /
DeepSpeed launch) and vLLM (`use_vllm: true` under trainer) are TRL's own.
"""

from __future__ import annotations

import os
from typing import Any

from toolkit.train import common
from toolkit.train.run import evaluate_run, finish, prepare


def train_grpo(experiment: str | os.PathLike, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    from trl import GRPOConfig, GRPOTrainer

    run = prepare(experiment, overrides, "grpo", GRPOConfig, roles={"prompt": ("dataset",)}, rewards=True)
    trainer = GRPOTrainer(model=run.model, reward_funcs=run.rewards.funcs, args=run.config,
                          train_dataset=run.train,
                          eval_dataset=run.eval if run.config.eval_strategy != "no" else None,
                          processing_class=run.tokenizer, peft_config=run.lora)
    trainer.train(resume_from_checkpoint=common.last_checkpoint(run.loaded))
    finish(run, trainer)
    return evaluate_run(run, trainer)
