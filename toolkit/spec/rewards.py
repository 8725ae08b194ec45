"""The reward spec (rulespecs/rewards.yaml): an action parser and weighted reward components.

The GRPO reward of the paper is r = lambda_f * r_format + lambda_a * r_action. Each term is a
*component*: a `kind` (the code that scores one completion, see toolkit.rewards.kinds; the
kinds' parameters are checked in toolkit.rewards.spec, where the kinds live), its
`params` and its `weight` (the lambda, passed to TRL as `reward_weights`). A new component that
reuses an existing kind with other parameters is a YAML edit only.

The parser states how an action is read from a completion: a regex `pattern` in which
`{actions}` stands for the alternation of the vocabulary, matched case-insensitively. The
vocabulary is the rule spec's `actions` (the file named by `rulespec`), so the parser and the
rules cannot drift apart. A completion naming two *different* actions is unparseable; naming
the same action twice is not.

Loading checks everything with the file and line of the offending field:
`rulespecs/rewards.yaml:31: components[1].weight: must be a number (got 'high')`.

The pattern runs on the `regex` module with a time bound (PARSE_TIMEOUT_S per completion)
rather than on `re`: a pattern with catastrophic backtracking (`(a+)+$`) would otherwise hang a
GRPO step for minutes. `regex` keeps Python's pattern syntax (named groups, look-arounds), which
RE2 would not, and is a wheel on every platform. Loading also runs the pattern on PROBES, long
adversarial texts, and refuses one that runs past the bound there; a completion that still
runs past it at scoring time is an error, never a silent "unparseable".
"""

from __future__ import annotations

import re
from typing import Any, ClassVar

import regex

from pydantic import BaseModel, ConfigDict, Field, field_validator
from pydantic_core import PydanticCustomError

PARSE_TIMEOUT_S = 0.25  # per completion; the shipped pattern takes microseconds
PROBE_CHARS = 4_000  # length of the adversarial probe texts run when the spec loads
WEIGHT_BOUND = 1e6


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


def _number(v: Any) -> Any:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise PydanticCustomError("number", "must be a number")
    return v


class ParserSpec(_Strict):
    pattern: str = Field(r"\b(?P<action>{actions})\b", max_length=4_096,
                         description="regex; '{actions}' is replaced by the vocabulary joined by '|'; "
                                     "the group 'action' (or the first group, or the whole match) is the action")
    vocabulary: list[str] | None = Field(None, description="actions to recognise; default: the rule spec's actions")
    aliases: dict[str, str] = Field(default_factory=dict,
                                    description="other words read as an action, e.g. {maintain: keep}")


class ComponentSpec(_Strict):
    SET_DEFAULT: ClassVar[str] = "params"  # `--set format.gamma=3` is components[format].params.gamma

    name: str = Field(pattern=r"^[A-Za-z_][A-Za-z0-9_]*$",
                      description="identifier; TRL logs the component as rewards/<name>/mean")
    kind: str
    weight: float = Field(ge=-WEIGHT_BOUND, le=WEIGHT_BOUND, description="finite, within +-1e6")
    params: dict[str, Any] = Field(default_factory=dict)
    description: str = ""

    @field_validator("weight", mode="before")
    @classmethod
    def _numeric(cls, v):
        return _number(v)


class RewardSpec(_Strict):
    SET_DEFAULT: ClassVar[str] = "components"  # `--set format.weight=2` names a component

    name: str
    description: str = ""
    rulespec: str = Field(description="rule spec path, relative to this file (action vocabulary, rule engine)")
    parser: ParserSpec = Field(default_factory=ParserSpec)
    components: list[ComponentSpec] = Field(min_length=1, max_length=64)


class ParserTimeout(ValueError):
    """The parser pattern ran past its time bound on one text."""


class ActionParser:
    """Reads the one action a completion names; `None` when it names none or two different ones."""

    def __init__(self, pattern: str, vocabulary: list[str], aliases: dict[str, str] | None = None, file: str = ""):
        self.file = file  # the reward spec it comes from, for errors
        self.vocabulary = [v.lower() for v in vocabulary]
        self.aliases = {k.lower(): v.lower() for k, v in (aliases or {}).items()}
        words = sorted(set(self.vocabulary) | set(self.aliases), key=len, reverse=True)
        self.source_pattern = pattern
        self.regex = regex.compile(pattern.replace("{actions}", "|".join(re.escape(w) for w in words)),
                                   regex.IGNORECASE | regex.VERSION0)

    def matches(self, text: str) -> list:
        """Every match, within PARSE_TIMEOUT_S (a ParserTimeout past it)."""
        try:
            return list(self.regex.finditer(text or "", timeout=PARSE_TIMEOUT_S))
        except TimeoutError:
            raise ParserTimeout(f"the action parser pattern {self.source_pattern!r} ran past {PARSE_TIMEOUT_S} s "
                                f"on a {len(text)}-character text (catastrophic backtracking?)") from None

    def probe(self) -> None:
        """Run the pattern on long adversarial texts: a catastrophic one fails here, when the spec loads."""
        words = self.vocabulary + list(self.aliases)
        for text in ("a" * PROBE_CHARS, " " * PROBE_CHARS, "ab" * (PROBE_CHARS // 2),
                     (" ".join(words) + " ") * (PROBE_CHARS // (len(" ".join(words)) + 1)) + "!",
                     "x" * (PROBE_CHARS - 1) + "!", "\n" * PROBE_CHARS):
            self.matches(text)

    def _word(self, m) -> str:
        if "action" in self.regex.groupindex:
            return m.group("action")
        return m.group(1) if self.regex.groups else m.group(0)

    def findall(self, text: str) -> list[str]:
        """Every action named, in order, as canonical (lower-case vocabulary) words."""
        out = []
        for m in self.matches(text):
            word = (self._word(m) or "").lower()
            word = self.aliases.get(word, word)
            if word in self.vocabulary:
                out.append(word)
        return out

    def __call__(self, text: str) -> str | None:
        found = set(self.findall(text))
        return found.pop() if len(found) == 1 else None

    def responses(self, template: str) -> dict[str, str]:
        """The response text for every action, made from one response (e.g. the target) by replacing
        the action it names, keeping its capitalisation: 'The recommended action is: Keep.' ->
        {'speed_up': '... Speed_up.', 'keep': '... Keep.', ...}."""
        matches = [m for m in self.matches(template)
                   if self.aliases.get(self._word(m).lower(), self._word(m).lower()) in self.vocabulary]
        if not matches:
            raise ValueError(f"the response {template!r} names no action the parser knows")
        group = "action" if "action" in self.regex.groupindex else (1 if self.regex.groups else 0)
        out = {}
        for action in self.vocabulary:
            text, shift = template, 0
            for m in matches:
                a, b = m.span(group)
                old = m.group(group)
                new = action.upper() if old.isupper() else action.capitalize() if old[:1].isupper() else action
                text = text[:a + shift] + new + text[b + shift:]
                shift += len(new) - (b - a)
            out[action] = text
        return out


__all__ = ["ActionParser", "ParserTimeout", "ComponentSpec", "RewardSpec"]
