"""Evaluation of Section 6: LLM policies in the loop, offline metrics (Table 2), closed-loop
BlueSky episodes with LLM and rule-based agents (Table 3, Figure 3)."""

from toolkit.evaluate.models import EvaluationError, ModelError, ModelRef, resolve_model, resolve_models


def __getattr__(name):  # heavy modules (torch, BlueSky) load on first use
    if name == "LLMPolicy":
        from toolkit.evaluate.policy import LLMPolicy
        return LLMPolicy
    if name == "evaluate_offline":
        from toolkit.evaluate.offline import evaluate_offline
        return evaluate_offline
    if name == "evaluate_closed_loop":
        from toolkit.evaluate.closed_loop import evaluate_closed_loop
        return evaluate_closed_loop
    raise AttributeError(name)


__all__ = ["EvaluationError", "LLMPolicy", "ModelError", "ModelRef", "evaluate_closed_loop", "evaluate_offline",
           "resolve_model", "resolve_models"]
