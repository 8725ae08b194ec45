# yaml-language-server: $schema=../schemas/rewards.json
# The GRPO reward of Section 5: r = lambda_f * r_format + lambda_a * r_action.
# Each component is one TRL reward function (logged as rewards/<name>/mean); its weight is the
# lambda, passed to GRPOConfig.reward_weights. `toolkit reward rulespecs/rewards.yaml
# --completion "The recommended action is: Hold." --target "The recommended action is: Hold."`
# prints each component. Adding a component that reuses a kind (format, action,
# rule_consistency) with other params is a YAML edit only.
name: paper
description: >
  Levenshtein format reward and centred action reward of the paper, plus a rule-consistency
  safety reward logged with weight 0 (monitoring only, so the total stays the paper's).
rulespec: deconfliction.yaml        # relative to this file: action vocabulary and rule engine

parser:
  # '{actions}' becomes the vocabulary (the rule spec's `actions`) joined by '|'; matched
  # case-insensitively. A completion naming two different actions is unparseable.
  pattern: '\b(?P<action>{actions})\b'

components:
  - name: format
    kind: format
    # The paper gives gamma in [1, inf) and no value for gamma or the lambdas; these are ours.
    # gamma 2 makes "... Accelerate." against a "... Hold." target score 0.58 instead of 0.76.
    weight: 1.0                     # lambda_f
    params: {gamma: 2.0}
  - name: action
    kind: action
    weight: 1.0                     # lambda_a
    params: {offset: 0.5}           # 1[action(y_hat) = action(y)] - 0.5, as in the paper
  - name: safety
    kind: rule_consistency
    weight: 0.0                     # logged, not optimised; raise it to reward safe choices
    description: >
      the rule's own action 0.5; an action some other firing rule prescribes and no override
      forbids 0; any other action -0.5; no single action -0.5
    params: {rule: 0.5, admissible: 0.0, violation: -0.5, unparseable: -0.5}
