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
                 max_new_tokens: int = 10, batch_size: int = 64, decision_interval_s: float | None = None,
                 min_new_tokens: int | None = None):
        if decoder not in DECODERS:
            raise ValueError(f"unknown decoder {decoder!r}; expected one of {', '.join(DECODERS)}")
        if tokenizer.chat_template is None:
            raise ValueError("the tokenizer has no chat template; the prompts are conversations")
        self.model, self.tokenizer, self.renderer, self.parser = model.eval(), tokenizer, renderer, parser
        self.decoder, self.name, self.max_new_tokens, self.batch_size = decoder, name, max_new_tokens, batch_size
        self.min_new_tokens = min_new_tokens   # benchmarks: force full-length answers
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
            extra = {"min_new_tokens": self.min_new_tokens} if self.min_new_tokens else {}
            out = self.model.generate(input_ids=ids, attention_mask=mask, max_new_tokens=self.max_new_tokens,
                                      do_sample=False, pad_token_id=self.pad_id, temperature=None, top_p=None,
                                      top_k=None, **extra)
        return self.tokenizer.batch_decode(out[:, ids.shape[1]:], skip_special_tokens=True)

    def _continuations(self, prompt: list[dict[str, str]]) -> tuple[list[int], list[list[int]]] | None:
        """Token ids of the generation prompt and of each action's continuation after it (the
        response and the end-of-turn marker: what SFT trains on); None if the full conversation
        does not tokenize as head + continuation."""
        head = self.tokenizer(self._prefix(prompt), add_special_tokens=False)["input_ids"]
        conts = []
        for a in ACTIONS:
            text = self.tokenizer.apply_chat_template(
                list(prompt) + [{"role": "assistant", "content": self.responses[a]}], tokenize=False)
            ids = self.tokenizer(text, add_special_tokens=False)["input_ids"]
            if ids[:len(head)] != head or len(ids) == len(head):
                return None
            conts.append(ids[len(head):])
        return head, conts

    def score(self, prompts: Sequence[list[dict[str, str]]]) -> list[list[float]]:
        """Log-likelihood of each action's response (in ACTIONS order) after each prompt.

        Shared work is done once: the system prompt's keys/values are computed once per policy
        and reused by every agent and step; one forward pass over the agents runs each prompt and
        the part of the response the three candidates share ("The recommended action is:"); one
        pass over agents x 3 rows scores the tokens where the candidates differ (the action word
        and what follows it). Exact: the same log-likelihoods as scoring every full sequence
        (`score_full`, the fallback when the tokenization does not split this way)."""
        parts = [self._continuations(p) for p in prompts]
        prefix = self._shared_prefix(prompts[0]) if all(parts) else None
        if prefix is None or any(h[:len(prefix[0])] != prefix[0] or len(h) <= len(prefix[0]) for h, _ in parts):
            return self.score_full(prompts)
        return self._score_shared(parts, prefix)

    def _shared_prefix(self, prompt: list[dict[str, str]]):
        """(token ids, per-layer keys/values) of what every prompt with this system message starts
        with: the system turn and the user turn's header; computed once per system message."""
        import torch

        system = tuple((m["role"], m["content"]) for m in prompt if m["role"] == "system")
        cache = getattr(self, "_prefix_cache", None)
        if cache is not None and cache[0] == system:
            return cache[1]
        probes = [self.tokenizer(self._prefix([*(dict(role=r, content=c) for r, c in system),
                                               {"role": "user", "content": u}]), add_special_tokens=False)["input_ids"]
                  for u in ("a", "z")]
        n = next((i for i, (x, y) in enumerate(zip(*probes)) if x != y), min(map(len, probes)))
        ids = probes[0][:n]
        if n < 2:
            self._prefix_cache = (system, None)
            return None
        with torch.inference_mode():
            out = self.model(input_ids=torch.tensor([ids], device=self.model.device), use_cache=True)
        kv = [(layer.keys, layer.values) for layer in _cache_of(out).layers]
        self._prefix_cache = (system, (ids, kv))
        return self._prefix_cache[1]

    def _score_shared(self, parts, prefix) -> list[list[float]]:
        import torch
        from transformers.cache_utils import DynamicCache

        ids0, kv = prefix
        P, B, K, dev = len(ids0), len(parts), len(ACTIONS), self.model.device
        rows1, common, rems = [], [], []
        for head, conts in parts:
            c = next((i for i in range(min(map(len, conts))) if len({t[i] for t in conts}) > 1),
                     min(map(len, conts)))
            c = min(c, min(map(len, conts)) - 1)       # every candidate keeps at least one own token
            rows1.append(head[P:] + conts[0][:c])
            common.append(c)
            rems.append([t[c:] for t in conts])
        ids1, mask1, _ = self._batch(rows1)
        W1 = ids1.shape[1]
        pos1 = P + (mask1.cumsum(-1) - 1).clamp(min=0)
        full1 = torch.cat([torch.ones(B, P, dtype=mask1.dtype, device=dev), mask1], 1)
        cache = DynamicCache(ddp_cache_data=[(k.expand(B, -1, -1, -1).contiguous(), v.expand(B, -1, -1, -1).contiguous())
                                             for k, v in kv], config=self.model.config)
        keep = max(common) + 1
        with torch.inference_mode():
            out1 = self.model(input_ids=ids1, attention_mask=full1, position_ids=pos1, use_cache=True,
                              logits_to_keep=keep, **{_CACHE_ARG: cache})
            logp1 = torch.log_softmax(out1.logits.float(), dim=-1)        # (B, keep, V)
            scores = torch.zeros(B, K, dtype=torch.float64)
            for i, c in enumerate(common):                                 # the shared response tokens
                if c:
                    tgt = ids1[i, W1 - c:]
                    scores[i] += float(logp1[i, keep - 1 - c:keep - 1].gather(-1, tgt[:, None]).sum())
            first = torch.tensor([[r[a][0] for a in range(K)] for r in rems], device=dev)
            scores += logp1[:, -1].gather(-1, first).double().cpu()       # each candidate's first own token
            tails = [r[a] for r in rems for a in range(K)]
            if max(map(len, tails)) > 1:                                   # and the rest, agents x 3 rows
                W2 = max(map(len, tails))
                ids2 = torch.full((B * K, W2), self.pad_id, dtype=torch.long)
                mask2 = torch.zeros((B * K, W2), dtype=torch.long)
                for j, t in enumerate(tails):
                    ids2[j, :len(t)] = torch.tensor(t)
                    mask2[j, :len(t)] = 1
                ids2, mask2 = ids2.to(dev), mask2.to(dev)
                cache2 = _cache_of(out1)
                cache2.batch_repeat_interleave(K)
                lens1 = mask1.sum(-1).repeat_interleave(K)
                pos2 = P + lens1[:, None] + torch.arange(W2, device=dev)[None, :]
                full2 = torch.cat([full1.repeat_interleave(K, 0), mask2], 1)
                out2 = self.model(input_ids=ids2, attention_mask=full2, position_ids=pos2, **{_CACHE_ARG: cache2})
                logp2 = torch.log_softmax(out2.logits[:, :-1].float(), dim=-1)
                tok = logp2.gather(-1, ids2[:, 1:, None])[..., 0] * mask2[:, 1:]
                scores += tok.sum(-1).double().cpu().view(B, K)
        return scores.tolist()

    def score_full(self, prompts: Sequence[list[dict[str, str]]]) -> list[list[float]]:
        """The same log-likelihoods the plain way: one forward pass over len(prompts) x 3 full
        sequences (prompt + response), left-padded; only the last positions' logits are kept."""
        import torch

        seqs, spans = [], []
        for p in prompts:
            got = self._continuations(p)
            if got is None:       # tokenization merges across the boundary: score the full texts
                head = self.tokenizer(self._prefix(p), add_special_tokens=False)["input_ids"]
                for a in ACTIONS:
                    text = self.tokenizer.apply_chat_template(
                        list(p) + [{"role": "assistant", "content": self.responses[a]}], tokenize=False)
                    ids = self.tokenizer(text, add_special_tokens=False)["input_ids"]
                    start = next((i for i, (x, y) in enumerate(zip(head, ids)) if x != y), len(head))
                    seqs.append(ids)
                    spans.append(len(ids) - start)
                continue
            head, conts = got
            for c in conts:
                seqs.append(head + c)
                spans.append(len(c))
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


def _forward_cache_arg() -> str:
    """transformers 5 names the cache argument `cache`; earlier versions `past_key_values`."""
    import inspect

    from transformers import Qwen2ForCausalLM
    return "cache" if "cache" in inspect.signature(Qwen2ForCausalLM.forward).parameters else "past_key_values"


def _cache_of(out):
    got = getattr(out, "cache", None)
    return got if got is not None else out.past_key_values


_CACHE_ARG = _forward_cache_arg()


def _has_tokenizer(folder) -> bool:
    from pathlib import Path
    f = Path(folder)
    return (f / "tokenizer_config.json").is_file() and ((f / "tokenizer.json").is_file()
                                                        or (f / "tokenizer.model").is_file())


__all__ = ["Counters", "DECODERS", "LLMPolicy"]
