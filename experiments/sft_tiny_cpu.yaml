# yaml-language-server: $schema=../schemas/experiment.json
# The SFT pipeline of experiments/sft_qwen_math_7b.yaml on a tiny model built locally: a
# random-initialised Qwen2 (hidden 64, 2 layers) and a byte-level BPE tokenizer trained on the
# dataset's own text, so the whole path runs on a CPU in minutes with no download.
#   toolkit train sft experiments/sft_tiny_cpu.yaml [--set max_steps=20 ...]
name: sft_tiny_cpu
stage: sft
description: SFT with LoRA on a tiny local Qwen2, CPU
model:
  tiny:
    hidden_size: 64
    num_hidden_layers: 2
    num_attention_heads: 8          # head dim 8: 8 heads learn the prompt-to-action map far faster than 4
    num_key_value_heads: 4
    intermediate_size: 256
    vocab_size: 1024               # byte-level BPE trained on the train split's prompts and responses
    initializer_range: 0.1         # random weights; Qwen2's 0.02 gives a base LoRA can hardly steer
    embedding_std: 0.25            # so that normed states x embeddings can reach confident logits
    seed: 0
dataset:
  path: ../out/default             # `toolkit build-dataset` output (relative to this file)
  train_split: train
  eval_split: validation
  columns: {prompt: prompt, completion: completion, action: action, target: target}
lora:                              # the paper's adapter, unchanged
  r: 8
  lora_alpha: 32
  lora_dropout: 0.05
  target_modules: [q_proj, k_proj, v_proj, up_proj, down_proj, gate_proj]
trainer:
  learning_rate: 3.0e-3            # a random-initialised base learns from the adapter alone: 30x the paper's 1e-4
  num_train_epochs: 1
  max_steps: 800                   # ~4.4 epochs of out/default (2,900 rows), ~13-20 min on 2 cores: validation 100%
  per_device_train_batch_size: 16
  optim: adamw_torch
  lr_scheduler_type: cosine
  warmup_steps: 0.05               # a float < 1 is a fraction of the steps
  max_length: 1024                 # the whole prompt fits; truncation would cut the completion
  bf16: false                      # CPU: full precision
  activation_checkpointing: false  # TRL's default is true; a tiny model needs no memory savings
  logging_steps: 10
  save_steps: 100
  save_total_limit: 2
  report_to: none
  dataloader_pin_memory: false     # no accelerator to pin for
  dataloader_num_workers: 0
rewards: ../rulespecs/rewards.yaml  # the action parser for the accuracy below
evaluation:
  split: validation
  method: both                     # greedy generation (the paper's criterion) and constrained scoring
  max_samples: 500
  batch_size: 64
  max_new_tokens: 10
output_dir: ../runs/sft_tiny_cpu
seed: 0
torch_threads: 1                   # on 2 cores shared with other work, 1 thread is 2-10x faster than 2
