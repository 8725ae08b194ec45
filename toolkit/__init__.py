"""toolkit: declared rule engines, prompts and rewards for LLM drone deconfliction."""

__version__ = "0.1.0"
