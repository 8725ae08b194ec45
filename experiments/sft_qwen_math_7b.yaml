# yaml-language-server: $schema=../schemas/experiment.json
# SFT with LoRA on Qwen2.5-Math-7B: the settings of Section 5 ("LLM Selection and Fine-Tuning").
#   toolkit train sft experiments/sft_qwen_math_7b.yaml
# Scaling out is TRL's own: `accelerate launch -m toolkit.cli train sft ...` (or a DeepSpeed
# config under trainer.deepspeed). Settings the paper leaves unstated keep TRL's defaults, as in
# the paper ("The rest of the parameters are set to default values").
name: sft_qwen_math_7b
stage: sft
description: Paper SFT run (LoRA r=8, alpha=32, dropout 0.05; lr 1e-4; one epoch; AdamW, cosine, warm-up)
model:
  name: Qwen/Qwen2.5-Math-7B       # the paper's "Qwen-Math-7B", the Base model
  dtype: bfloat16                  # mixed precision (the paper trained on two RTX 3090s)
dataset:
  path: ../out/paper               # `toolkit build-dataset experiments/datasets/paper.yaml` (~38K samples)
  train_split: train
  eval_split: validation
  columns: {prompt: prompt, completion: completion, action: action, target: target}
lora:
  r: 8
  lora_alpha: 32
  lora_dropout: 0.05
  target_modules: [q_proj, k_proj, v_proj, up_proj, down_proj, gate_proj]   # attention and feed-forward
trainer:
  learning_rate: 1.0e-4            # the paper's SFT rate (TRL's SFT default is 2e-5)
  num_train_epochs: 1              # "a single epoch"
  optim: adamw_torch               # AdamW (TRL's default is the fused variant, adamw_torch_fused)
  lr_scheduler_type: cosine        # "cosine learning-rate schedule" (the default is linear)
  warmup_steps: 0.03               # "warm-up steps"; the count is unstated: 3% of the steps (a float < 1 is a ratio)
  bf16: true                       # mixed precision
  # TRL defaults kept, stated for the record: per_device_train_batch_size 8, max_length 1024
  # (the prompts are ~300-450 tokens), completion-only loss on prompt/completion data,
  # activation (gradient) checkpointing on, logging_steps 10, save_steps 500.
  report_to: none
rewards: ../rulespecs/rewards.yaml  # its action parser scores the validation accuracy
evaluation:
  split: validation
  method: both
  max_samples: 1000
  batch_size: 32
  max_new_tokens: 10               # "we restricted output generation to 10 tokens"
output_dir: ../runs/sft_qwen_math_7b
seed: 0
