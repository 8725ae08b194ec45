"""Rule specs compiled into engines: native (plain Python / numpy) and durable_rules."""

from toolkit.rules.engine import Decision, Engine, EngineError, load_engine
from toolkit.spec.manifest import RuleSetup


def load_rules(setup: RuleSetup, engine: str = "native"):
    """The engine of a rule set-up (spec file, parameter overrides, seed): how every stage that
    works with a dataset's rules loads them, so labels, rewards and rule agents agree."""
    return load_engine(setup.path, dict(setup.parameters) or None, seed=setup.seed, engine=engine)


__all__ = ["Decision", "Engine", "EngineError", "RuleSetup", "load_engine", "load_rules"]
