# yaml-language-server: $schema=../../schemas/dataset.json
# Paper scale (Section 4: "over 38K state-action samples"): the same pipeline as default.yaml
# with enough episodes for ~38K samples (~1,750 samples per episode).
name: frisco-paper
description: Paper-scale Frisco dataset (~38K samples)
scenario: ../scenarios/frisco.yaml
episodes: 22
seed: 0
rules: ../../rulespecs/deconfliction.yaml
descriptors: ../../rulespecs/descriptors.yaml
templates: ../../templates
splits: {train: 0.8, validation: 0.1, test: 0.1}
output:
  dir: out/paper
workers: 0
