"""Rule specs compiled into engines: native (plain Python / numpy) and durable_rules."""

from toolkit.rules.engine import Decision, Engine, EngineError, load_engine

__all__ = ["Decision", "Engine", "EngineError", "load_engine"]
