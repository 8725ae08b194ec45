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
record:
  every: 5     # every 5th decision (5 s): ~2K samples per episode of 20-30 drones, the paper's
               # ~38K over 22 episodes; every decision (1 s) would give ~5x that
splits: {train: 0.8, validation: 0.1, test: 0.1}
output:
  dir: out/paper
workers: 0
