# yaml-language-server: $schema=../schemas/evaluation.json
# Section 6 on the CPU with the tiny models: Table 2 on the default dataset's test split and
# Table 3 / Figure 3 in scenarios A, B, C, for the untrained tiny base, the SFT and GRPO runs of
# the tiny experiments and the rule engine itself (the reference row).
#   toolkit build-dataset                                   # out/default
#   toolkit train sft experiments/sft_tiny_cpu.yaml         # runs/sft_tiny_cpu
#   toolkit train grpo experiments/grpo_tiny_cpu.yaml       # runs/grpo_tiny_cpu
#   toolkit evaluate offline experiments/eval_tiny_cpu.yaml
#   toolkit evaluate closed-loop experiments/eval_tiny_cpu.yaml [--episodes 10 ...]
# Any command-line option overrides the value here. Paths are relative to this file.
name: eval_tiny_cpu
description: Tables 2 and 3 for the tiny CPU models and the rule engine
models:
  - {label: Base, model: ../runs/sft_tiny_cpu/base_model}   # the random-initialised tiny model, untrained
  - {label: SFT, model: sft_tiny_cpu.yaml}                  # an experiment: its run's adapter on its base
  - {label: GRPO, model: grpo_tiny_cpu.yaml}
  - {label: Rules, model: rules}                            # 100% offline by construction; closed-loop reference
dataset: ../out/default        # offline: the split scored; closed loop: renders the Base model's prompts
split: test
decoder: score                 # constrained scoring, never unparseable; `generate` is the paper's decoder
scenarios: [A, B, C]           # experiments/scenarios/{A,B,C}.yaml (Figure 3)
episodes: 3                    # the paper: 10
llm_agents: 10                 # Section 6: 10 LLM agents per episode, the rest rule-based
seed: 0
workers: 1                     # 0 = one process per core (an LLM and a BlueSky each)
threads: 1                     # torch threads per process; 1 is fastest on shared cores
output_dir: ../runs/eval_tiny_cpu
