# yaml-language-server: $schema=../schemas/experiment.json
# The GRPO pipeline of experiments/grpo_qwen_math_7b.yaml on the tiny local model (the same
# tiny spec and seed as sft_tiny_cpu.yaml, so the same base), on a CPU in minutes.
#   toolkit train grpo experiments/grpo_tiny_cpu.yaml [--set max_steps=5 ...]
name: grpo_tiny_cpu
stage: grpo
description: GRPO with LoRA on a tiny local Qwen2, CPU
model:
  tiny:
    hidden_size: 64
    num_hidden_layers: 2
    num_attention_heads: 8          # head dim 8: 8 heads learn the prompt-to-action map far faster than 4
    num_key_value_heads: 4
    intermediate_size: 256
    vocab_size: 1024
    initializer_range: 0.1
    embedding_std: 0.25
    seed: 0
dataset:
  path: ../out/default
  train_split: train
  eval_split: validation
  columns: {prompt: prompt, target: target, action: action, observation: observation}
lora:
  r: 8
  lora_alpha: 32
  lora_dropout: 0.05
  target_modules: [q_proj, k_proj, v_proj, up_proj, down_proj, gate_proj]
trainer:
  learning_rate: 1.0e-3            # a random base needs far more than the paper's 5e-6 to move in 100 steps
  num_train_epochs: 1
  max_steps: 100
  optim: adamw_torch
  lr_scheduler_type: cosine
  warmup_steps: 0.05
  per_device_train_batch_size: 8   # 2 prompts x 4 generations per step
  num_generations: 4               # as the paper
  temperature: 1.0                 # as the 7B experiment (the paper's "maximum temperature")
  max_completion_length: 10        # as the paper
  scale_rewards: none              # Eq. 1: centred, not std-scaled
  loss_type: grpo                  # see grpo_qwen_math_7b.yaml
  beta: 0.0
  bf16: false                      # CPU
  activation_checkpointing: false  # TRL's default true; a tiny model needs no memory savings
  logging_steps: 5
  save_steps: 50
  save_total_limit: 2
  report_to: none
  dataloader_pin_memory: false     # no accelerator to pin for
rewards: ../rulespecs/rewards.yaml
evaluation:
  split: validation
  method: score                    # constrained scoring: fast, and never unparseable
  max_samples: 200
  batch_size: 64
  max_new_tokens: 10
output_dir: ../runs/grpo_tiny_cpu
seed: 0
torch_threads: 1
