# yaml-language-server: $schema=../schemas/experiment.json
# GRPO with LoRA on Qwen2.5-Math-7B: the settings of Sections 3.2 and 5.
#   toolkit train grpo experiments/grpo_qwen_math_7b.yaml
# GRPO starts from the Base model (the paper compares Base, SFT and GRPO as separate
# strategies). The reward is rulespecs/rewards.yaml: r = lambda_f r_format + lambda_a r_action,
# one TRL reward function per component, with the components' weights as reward_weights.
# Generation is TRL's (transformers, or vLLM with `use_vllm: true`); scaling out is
# `accelerate launch` / DeepSpeed. Where TRL's GRPOConfig defaults differ from the paper, the
# value is stated here with the reason.
name: grpo_qwen_math_7b
stage: grpo
description: Paper GRPO run (LoRA r=8, alpha=32, dropout 0.05; lr 5e-6; 4 generations; 10 tokens)
model:
  name: Qwen/Qwen2.5-Math-7B
  dtype: bfloat16
dataset:
  path: ../out/paper
  train_split: train
  eval_split: validation
  # the prompt, and the columns the reward components read (target: format; action: action;
  # observation: the rule-consistency component)
  columns: {prompt: prompt, target: target, action: action, observation: observation}
lora:
  r: 8
  lora_alpha: 32
  lora_dropout: 0.05
  target_modules: [q_proj, k_proj, v_proj, up_proj, down_proj, gate_proj]
trainer:
  learning_rate: 5.0e-6            # the paper's GRPO rate (TRL's default 1e-6)
  num_train_epochs: 1
  optim: adamw_torch
  lr_scheduler_type: cosine
  warmup_steps: 0.03
  bf16: true
  num_generations: 4               # "sampled four candidate responses per prompt" (TRL's default 8)
  temperature: 1.0                 # "maximum temperature": we read it as 1.0, sampling from the model's
                                   # own unscaled distribution, the highest value at which the samples
                                   # still come from the policy being optimised (TRL scales the logits
                                   # of both generation and the loss by it); equal to TRL's default
  max_completion_length: 10        # "we restricted output generation to 10 tokens" (TRL's default 512)
  scale_rewards: none              # Eq. 1: A_k = R_k - mean_j R_j, centred, not divided by the std
                                   # (TRL's default "group" divides by the group std; false = "none")
  loss_type: grpo                  # Eq. 2 is an expectation over sampled responses, each counting the
                                   # same: TRL's "grpo" averages the clipped token terms within each
                                   # response, then over responses (TRL's default "dapo" weighs by tokens)
  beta: 0.0                        # no KL term in Eq. 2 (TRL's default, stated)
  epsilon: 0.2                     # the clip range of Eq. 2; unstated in the paper: TRL's default
  # TRL defaults kept: per_device_train_batch_size 8 (2 prompts x 4 generations per device and
  # step; the generation batch must be divisible by num_generations), num_iterations 1,
  # activation (gradient) checkpointing on, logging_steps 10.
  report_to: none
rewards: ../rulespecs/rewards.yaml
evaluation:
  split: validation
  method: both
  max_samples: 1000
  batch_size: 32
  max_new_tokens: 10
output_dir: ../runs/grpo_qwen_math_7b
seed: 0
