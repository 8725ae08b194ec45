# yaml-language-server: $schema=../../schemas/dataset.json
# The shipped default dataset without its declared sampling: the rows in their natural mix (81%
# hold, one row per recorded decision). The baseline the default's sampling is measured against
# (README, "The measured effect on the tiny SFT").
# `toolkit build-dataset experiments/datasets/natural.yaml` builds it into out/natural.
name: frisco-natural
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
  dir: out/natural
  parquet: true
workers: 0                     # one simulation process per core
