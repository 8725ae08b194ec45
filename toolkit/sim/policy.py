"""The policy interface the simulation loop drives: observations in, actions out, per step.

One call receives the observations of every agent this policy controls at one decision
step, so an LLM policy can batch them into one forward pass.
"""

from __future__ import annotations

from typing import Protocol, Sequence, runtime_checkable

from toolkit.spec.observation import Observation


@runtime_checkable
class Policy(Protocol):
    name: str

    def act(self, observations: Sequence[Observation]) -> list[str]:
        """One action (a name of the policy's rule spec `actions`) per observation, in order."""
        ...
