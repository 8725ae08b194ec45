# yaml-language-server: $schema=../../schemas/dataset.json
# The shipped default dataset with declared sampling: one row per distinct prompt and label,
# a synthetic row for every cell the training episodes never reach, rules balanced in train.
# `toolkit build-dataset experiments/datasets/sampled.yaml` builds it into out/sampled.
name: frisco-sampled
description: Frisco scenario draws (4-6 routes, 20-30 drones), rule-labelled, Appendix C prompts
scenario: ../scenarios/frisco.yaml
episodes: 6
seed: 0
rules: ../../rulespecs/deconfliction.yaml
rule_parameters: {}            # e.g. {safe_distance_m: 500}; decision_interval_s follows the scenario
descriptors: ../../rulespecs/descriptors.yaml
descriptor_overrides: {}
templates: ../../templates
record:
  configs: [X, Y]              # every ownship of both configurations
  every: 1                     # at every decision step
splits: {train: 0.7, validation: 0.15, test: 0.15}   # by episode: no episode in two splits
output:
  dir: out/sampled
  parquet: true
workers: 0                     # one simulation process per core
dedup: prompt
augment: {cover: cells, per_cell: 1}
balance: {by: rule_id, max_share: 0.3, min_count: 100}
coverage: {min_rule_samples: 20}
