"""A causal LM (base, or base + LoRA adapter) as a Policy of the simulation loop.

Every agent's observation is rendered with the templates the model was trained on (the
renderer built from its dataset manifest), wrapped by the tokenizer's chat template with the
generation prompt, and all agents of a step go through the model together:

- `generate` (the paper's decoder): greedy decoding of at most `max_new_tokens` (10, as in the
  paper), one left-padded batch; the text is read by the reward spec's action parser. An
  unparseable answer (no action, or two different ones) flies `hold` and is counted in `invalid`.
- `score` (constrained): the log-likelihood of each of the three responses the response
  template renders ("The recommended action is: Accelerate." ...), computed in one forward pass
  over agents x 3 sequences; the most likely response wins. It can never be unparseable.

Both decoders left-pad and pass explicit position ids, so a row of a batch sees exactly what it
would see alone; the scorer asks the model only for the logits of the last positions (the
responses), which keeps a 150k-token vocabulary from materialising logits for whole prompts.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Sequence

from toolkit.spec.observation import ACTIONS, Observation

DECODERS = ("score", "generate")


@dataclass
class Counters:
    """Decisions, unparseable answers and wall time; `latency_per_decision_s` is the headline."""

    decisions: int = 0
    invalid: int = 0
    steps: int = 0
    seconds: float = 0.0
    step_seconds: list[float] = field(default_factory=list)
    step_sizes: list[int] = field(default_factory=list)

    @property
    def latency_per_decision_s(self) -> float | None:
        return self.seconds / self.decisions if self.decisions else None

    @property
    def invalid_rate(self) -> float | None:
        return self.invalid / self.decisions if self.decisions else None

    def as_dict(self) -> dict[str, Any]:
        return {"decisions": self.decisions, "invalid": self.invalid, "steps": self.steps,
                "seconds": round(self.seconds, 6), "latency_per_decision_s": self.latency_per_decision_s,
                "invalid_rate": self.invalid_rate,
                "latency_per_step_s": self.seconds / self.steps if self.steps else None}


class LLMPolicy:
    """The Policy protocol (`name`, `act`) over a Hugging Face causal LM."""

    def __init__(self, model, tokenizer, renderer, parser, decoder: str = "score", name: str = "llm",
                 max_new_tokens: int = 10, batch_size: int = 64, decision_interval_s: float | None = None):
        if decoder not in DECODERS:
            raise ValueError(f"unknown decoder {decoder!r}; expected one of {', '.join(DECODERS)}")
        if tokenizer.chat_template is None:
            raise ValueError("the tokenizer has no chat template; the prompts are conversations")
        self.model, self.tokenizer, self.renderer, self.parser = model.eval(), tokenizer, renderer, parser
        self.decoder, self.name, self.max_new_tokens, self.batch_size = decoder, name, max_new_tokens, batch_size
        if decision_interval_s is not None:
            self.decision_interval_s = float(decision_interval_s)
        self.pad_id = tokenizer.pad_token_id if tokenizer.pad_token_id is not None else tokenizer.eos_token_id
        self.responses = {a: renderer.response(a) for a in ACTIONS}
        for a, text in self.responses.items():   # the scorer's candidates must parse to their own action
            if parser(text) != a:
                raise ValueError(f"the response template renders {text!r} for {a!r}, which the action parser "
                                 f"reads as {parser(text)!r}")
        self.counters = Counters()
        self.last_texts: list[str] = []

    # -- loading ------------------------------------------------------------------------------
    @classmethod
    def load(cls, base: str, adapter: str | None = None, *, renderer, parser, decoder: str = "score",
             name: str = "llm", dtype: str = "auto", device: str | None = None, merge: bool = True,
             **kwargs) -> "LLMPolicy":
        """Load the base model (hub id or folder), put the LoRA adapter on it (merged for speed)."""
        import torch
        from transformers import AutoModelForCausalLM, AutoTokenizer

        device = device or ("cuda" if torch.cuda.is_available() else "cpu")
        torch_dtype = dtype if dtype == "auto" else getattr(torch, dtype)
        tok_source = adapter if adapter and _has_tokenizer(adapter) else base
        tokenizer = AutoTokenizer.from_pretrained(str(tok_source))
        model = AutoModelForCausalLM.from_pretrained(str(base), dtype=torch_dtype)
        if adapter:
            from peft import PeftModel
            model = PeftModel.from_pretrained(model, str(adapter))
            if merge:
                model = model.merge_and_unload()
        model.to(device)
        return cls(model, tokenizer, renderer, parser, decoder=decoder, name=name, **kwargs)

    # -- the Policy protocol -------------------------------------------------------------------
    def act(self, observations: Sequence[Observation]) -> list[str]:
        prompts = [self.renderer.prompt_messages(o) for o in observations]
        return [a or "hold" for a in self.predict(prompts)]

    def predict(self, prompts: Sequence[list[dict[str, str]]]) -> list[str | None]:
        """One action per prompt (system + user messages); None where a generation is unparseable
        (counted in `counters.invalid`; `act` flies hold instead)."""
        if not prompts:
            return []
        t0 = time.perf_counter()
        out: list[str | None] = []
        texts: list[str] = []
        for k in range(0, len(prompts), self.batch_size):
            chunk = list(prompts[k:k + self.batch_size])
            if self.decoder == "generate":
                got = self.generate_texts(chunk)
                texts += got
                out += [self.parser(t) for t in got]
            else:
                scores = self.score(chunk)
                out += [ACTIONS[max(range(len(ACTIONS)), key=s.__getitem__)] for s in scores]
        dt = time.perf_counter() - t0
        c = self.counters
        c.decisions += len(prompts)
        c.invalid += sum(a is None for a in out)
        c.steps += 1
        c.seconds += dt
        c.step_seconds.append(dt)
        c.step_sizes.append(len(prompts))
        self.last_texts = texts
        return out

    def reset_counters(self) -> Counters:
        old, self.counters = self.counters, Counters()
        return old

    # -- decoders ------------------------------------------------------------------------------
    def _prefix(self, prompt: list[dict[str, str]]) -> str:
        return self.tokenizer.apply_chat_template(prompt, tokenize=False, add_generation_prompt=True)

    def _batch(self, seqs: list[list[int]]):
        """Left-padded ids, attention mask and position ids (0 at each row's first real token)."""
        import torch

        width = max(map(len, seqs))
        ids = torch.full((len(seqs), width), self.pad_id, dtype=torch.long)
        mask = torch.zeros((len(seqs), width), dtype=torch.long)
        for i, s in enumerate(seqs):
            ids[i, width - len(s):] = torch.tensor(s, dtype=torch.long)
            mask[i, width - len(s):] = 1
        pos = (mask.cumsum(-1) - 1).clamp(min=0)
        dev = self.model.device
        return ids.to(dev), mask.to(dev), pos.to(dev)

    def generate_texts(self, prompts: Sequence[list[dict[str, str]]]) -> list[str]:
        """Greedy continuations (at most max_new_tokens) of a left-padded batch, special tokens dropped."""
        import torch

        seqs = [self.tokenizer(self._prefix(p), add_special_tokens=False)["input_ids"] for p in prompts]
        ids, mask, _ = self._batch(seqs)
        with torch.inference_mode():
            out = self.model.generate(input_ids=ids, attention_mask=mask, max_new_tokens=self.max_new_tokens,
                                      do_sample=False, pad_token_id=self.pad_id, temperature=None, top_p=None,
                                      top_k=None)
        return self.tokenizer.batch_decode(out[:, ids.shape[1]:], skip_special_tokens=True)

    def score(self, prompts: Sequence[list[dict[str, str]]]) -> list[list[float]]:
        """Log-likelihood of each action's response (in ACTIONS order) after each prompt: one forward
        pass over len(prompts) x 3 sequences. The scored tokens are those the full conversation adds
        after the generation prompt (what SFT trains on: the response and the end-of-turn marker)."""
        import torch

        seqs, spans = [], []
        for p in prompts:
            head_text = self._prefix(p)
            head = self.tokenizer(head_text, add_special_tokens=False)["input_ids"]
            for a in ACTIONS:
                full_text = self.tokenizer.apply_chat_template(
                    list(p) + [{"role": "assistant", "content": self.responses[a]}], tokenize=False)
                ids = self.tokenizer(full_text, add_special_tokens=False)["input_ids"]
                start = len(head) if ids[:len(head)] == head else \
                    next(i for i, (x, y) in enumerate(zip(head, ids)) if x != y)
                seqs.append(ids)
                spans.append(len(ids) - start)          # scored tokens at the end of the row
        keep = max(spans) + 1
        ids, mask, pos = self._batch(seqs)
        with torch.inference_mode():
            logits = self.model(input_ids=ids, attention_mask=mask, position_ids=pos,
                                logits_to_keep=keep).logits.float()
        # logits[:, j] predicts token width - keep + j + 1
        logp = torch.log_softmax(logits[:, :-1], dim=-1)
        target = ids[:, ids.shape[1] - keep + 1:]
        tok = logp.gather(-1, target[..., None])[..., 0]          # (rows, keep - 1)
        scores = [float(tok[i, tok.shape[1] - n:].sum()) for i, n in enumerate(spans)]
        return [scores[k:k + len(ACTIONS)] for k in range(0, len(scores), len(ACTIONS))]


def _has_tokenizer(folder) -> bool:
    from pathlib import Path
    f = Path(folder)
    return (f / "tokenizer_config.json").is_file() and ((f / "tokenizer.json").is_file()
                                                        or (f / "tokenizer.model").is_file())


__all__ = ["Counters", "DECODERS", "LLMPolicy"]
