# yaml-language-server: $schema=../../schemas/dataset.json
# The shipped default dataset: small enough to build in about two minutes on 2 cores.
# `toolkit build-dataset` (no argument) builds it into out/default. Its declared sampling (one
# row per distinct prompt, a synthetic row for every decision cell the training episodes never
# reach, rules balanced in train) is what trained the tiny SFT best (README, "The measured
# effect on the tiny SFT"); experiments/datasets/natural.yaml is the same without it.
name: frisco-default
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
  every: 5                     # every 5th decision step (5 s at sim.yaml's 1 s interval): the
                               # sample count of the earlier 5 s interval, so builds and CI stay
                               # as fast; consecutive 1 s decisions are near duplicates anyway
splits: {train: 0.7, validation: 0.15, test: 0.15}   # by episode: no episode in two splits
output:
  dir: out/default
  parquet: true
workers: 0                     # one simulation process per core
dedup: prompt                  # one row per distinct (prompt, label), `count` = rows it stands for
augment: {cover: cells, per_cell: 1}                     # train only; test never unless listed
balance: {by: rule_id, max_share: 0.3, min_count: 100}   # train only; evaluation splits keep their mix
coverage: {min_rule_samples: 20}
