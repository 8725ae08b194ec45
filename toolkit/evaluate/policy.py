"""A causal LM (base, or base + LoRA adapter) as a Policy of the simulation loop.

Every agent's observation is rendered with the templates the model was trained on (the
renderer built from its dataset manifest), wrapped by the tokenizer's chat template with the
generation prompt, and all agents of a step go through the model together:

- `generate` (the paper's decoder): greedy decoding of at most `max_new_tokens` (10, as in the
  paper), one left-padded batch; the text is read by the reward spec's action parser. An
  unparseable answer (no action, or two different ones) flies the rule spec's first action that
  changes nothing (its first action if none does) and is counted in `invalid`.
- `score` (constrained): the log-likelihood of the response the response template renders for
  each of the rule spec's K declared actions ("The recommended action is: <Action>."), computed
  in one forward pass over agents x K sequences; the most likely response wins. It can never be
  unparseable.

Identical prompts of a step are answered once, and with a `DecisionCache` (toolkit.evaluate.cache)
so are prompts answered in earlier steps or episodes: both decoders are deterministic, so the
cache changes no answer, only how many the model computes.

Both decoders left-pad and pass explicit position ids, so a row of a batch sees exactly what it
would see alone; the scorer asks the model only for the logits of the last positions (the
responses), which keeps a 150k-token vocabulary from materialising logits for whole prompts.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Sequence

from toolkit.evaluate.cache import DecisionCache
from toolkit.spec.observation import Observation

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
                 min_new_tokens: int | None = None, cache: DecisionCache | None = None,
                 model_id: tuple[str, ...] = ("model",)):
        if decoder not in DECODERS:
            raise ValueError(f"unknown decoder {decoder!r}; expected one of {', '.join(DECODERS)}")
        if tokenizer.chat_template is None:
            raise ValueError("the tokenizer has no chat template; the prompts are conversations")
        self.model, self.tokenizer, self.renderer, self.parser = model.eval(), tokenizer, renderer, parser
        self.decoder, self.name, self.max_new_tokens, self.batch_size = decoder, name, max_new_tokens, batch_size
        self.min_new_tokens = min_new_tokens   # benchmarks: force full-length answers
        self.cache, self.model_id = cache, tuple(model_id)   # model_id: what names the weights
        if decision_interval_s is not None:
            self.decision_interval_s = float(decision_interval_s)
        self.pad_id = tokenizer.pad_token_id if tokenizer.pad_token_id is not None else tokenizer.eos_token_id
        self.actions = renderer.actions   # the rule spec's: what the simulator makes of the answers
        self.names = self.actions.names
        self.fallback = self.actions.neutral or self.names[0]
        self.responses = renderer.check_responses(parser)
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
        kwargs.setdefault("model_id", (str(base), str(adapter or ""), dtype))
        return cls(model, tokenizer, renderer, parser, decoder=decoder, name=name, **kwargs)

    # -- the Policy protocol -------------------------------------------------------------------
    def act(self, observations: Sequence[Observation]) -> list[str]:
        prompts = [self.renderer.prompt_messages(o) for o in observations]
        return [a or self.fallback for a in self.predict(prompts)]

    def predict(self, prompts: Sequence[list[dict[str, str]]]) -> list[str | None]:
        """One action per prompt (system + user messages); None where a generation is unparseable
        (counted in `counters.invalid`; `act` flies the fallback action instead)."""
        if not prompts:
            return []
        t0 = time.perf_counter()
        keys = [tuple((m["role"], m["content"]) for m in p) for p in prompts]
        first: dict[tuple, int] = {}                # identical prompts (common: the descriptors are
        for i, k in enumerate(keys):                # qualitative) are answered once: exact
            first.setdefault(k, i)
        known: dict[tuple, tuple[str | None, str | None]] = {}
        if self.cache is not None:                  # and so are those answered in earlier steps
            model_key = self.model_key()
            digests = {k: self.cache.key(model_key, prompts[i]) for k, i in first.items()}
            for k, d in digests.items():
                hit = self.cache.get(d)
                if hit is not None:
                    known[k] = hit
        todo = [k for k in first if k not in known]
        unique = [list(prompts[first[k]]) for k in todo]
        answers: list[str | None] = []
        texts: list[str | None] = []
        for k in range(0, len(unique), self.batch_size):
            chunk = unique[k:k + self.batch_size]
            if self.decoder == "generate":
                got = self.generate_texts(chunk)
                texts += got
                answers += [self.parser(t) for t in got]
            else:
                scores = self.score(chunk)
                answers += [self.names[max(range(len(self.names)), key=s.__getitem__)] for s in scores]
                texts += [None] * len(scores)
        for k, a, t in zip(todo, answers, texts):
            known[k] = (a, t)
            if self.cache is not None:
                self.cache.put(digests[k], (a, t))
        if self.cache is not None:
            self.cache.count(len(prompts), len(prompts) - len(todo))
        out = [known[k][0] for k in keys]
        texts = [known[k][1] for k in keys] if self.decoder == "generate" else []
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

    def model_key(self) -> tuple:
        """What a cached answer depends on besides the prompt: the model and adapter, the decoder
        and, for generation, its token budget; for scoring, the declared actions' responses (the
        candidates, in order)."""
        budget = ((self.max_new_tokens, self.min_new_tokens) if self.decoder == "generate"
                  else tuple((a, self.responses[a]) for a in self.names))
        return (*self.model_id, self.decoder, *budget)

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
        response and the end-of-turn marker: what SFT trains on), tokenizing the full texts; None if
        a full conversation does not tokenize as head + continuation."""
        head = self.tokenizer(self._prefix(prompt), add_special_tokens=False)["input_ids"]
        conts = []
        for a in self.names:
            text = self.tokenizer.apply_chat_template(
                list(prompt) + [{"role": "assistant", "content": self.responses[a]}], tokenize=False)
            ids = self.tokenizer(text, add_special_tokens=False)["input_ids"]
            if ids[:len(head)] != head or len(ids) == len(head):
                return None
            conts.append(ids[len(head):])
        return head, conts

    def _layout(self, system: tuple):
        """For one system message: the text and ids every prompt starts with (system turn and user
        header) and each action's continuation ids, from two probe conversations; None when the
        chat template does not split that way. Lets a prompt be tokenized from its user turn on."""
        cache = self.__dict__.setdefault("_layouts", {})
        if system in cache:
            return cache[system]
        sys_msgs = [{"role": r, "content": c} for r, c in system]
        heads = [self._prefix(sys_msgs + [{"role": "user", "content": u}]) for u in ("a", "z")]
        n = next((i for i, (x, y) in enumerate(zip(*heads)) if x != y), 0)
        layout = None
        if n > 0:
            prefix_text = heads[0][:n]
            probe = sys_msgs + [{"role": "user", "content": "a"}]
            got = self._continuations(probe)
            prefix_ids = self.tokenizer(prefix_text, add_special_tokens=False)["input_ids"]
            if got and got[0][:len(prefix_ids)] == prefix_ids and len(prefix_ids) > 1:
                layout = (prefix_text, prefix_ids, got[1])
        cache[system] = layout
        return layout

    def _tokenize_for_scoring(self, prompts) -> list[tuple[list[int], list[list[int]]] | None]:
        """(head ids, continuation ids per action) per prompt. Fast path: only the text after the
        shared system prefix is tokenized, and the continuations are the layout's; the first
        prompts a policy sees are also tokenized in full and compared, and any difference turns the
        fast path off for good."""
        out: list = [None] * len(prompts)
        fast: dict[int, tuple] = {}
        for i, p in enumerate(prompts):
            system = tuple((m["role"], m["content"]) for m in p if m["role"] == "system")
            layout = self._layout(system) if getattr(self, "_fast_tokens", True) else None
            head_text = self._prefix(p)
            if layout is None or not head_text.startswith(layout[0]):
                out[i] = self._continuations(p)
            else:
                fast[i] = (layout, head_text[len(layout[0]):])
        if fast:
            idx = list(fast)
            tails = self.tokenizer([fast[i][1] for i in idx], add_special_tokens=False)["input_ids"]
            for i, tail in zip(idx, tails):
                layout = fast[i][0]
                out[i] = (layout[1] + tail, layout[2])
            checked = self.__dict__.setdefault("_checked", 0)
            for i in idx[:max(0, 16 - checked)]:
                self._checked += 1
                if self._continuations(prompts[i]) != out[i]:
                    self._fast_tokens = False
                    return [self._continuations(p) for p in prompts]
        return out

    def score(self, prompts: Sequence[list[dict[str, str]]]) -> list[list[float]]:
        """Log-likelihood of each action's response (in the spec's order) after each prompt.

        Shared work is done once: the system prompt's keys/values are computed once per policy
        and reused by every agent and step; one forward pass over the agents runs each prompt and
        the part of the response the K candidates share ("The recommended action is:"); one
        pass over agents x K rows scores the tokens where the candidates differ (the action word
        and what follows it). Exact: the same log-likelihoods as scoring every full sequence
        (`score_full`, the fallback when the tokenization does not split this way)."""
        parts = self._tokenize_for_scoring(prompts)
        prefix = self._shared_prefix(prompts[0]) if all(parts) else None
        if prefix is None or self.model.config._attn_implementation not in ("sdpa", "eager") \
                or any(h[:len(prefix[0])] != prefix[0] or len(h) <= len(prefix[0]) for h, _ in parts):
            return self.score_full(prompts)
        out: list = [None] * len(parts)
        for group in _buckets([len(h) - len(prefix[0]) for h, _ in parts]):   # similar lengths: little padding
            for i, sc in zip(group, self._score_shared([parts[i] for i in group], prefix)):
                out[i] = sc
        return out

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

    def _mask(self, allowed):
        """A 4D (batch, 1, query, key) mask in the form the model's attention takes: bool for SDPA,
        additive float for eager."""
        import torch

        if self.model.config._attn_implementation == "sdpa":
            return allowed[:, None]
        zero = torch.zeros((), dtype=self.model.dtype, device=allowed.device)
        return torch.where(allowed, zero, torch.finfo(self.model.dtype).min)[:, None]

    def _score_shared(self, parts, prefix) -> list[list[float]]:
        """One forward pass, one row per agent, on top of the cached system prefix:

            [left padding | the prompt after the prefix | the response tokens the K candidates
             share | candidate 1's own tokens | candidate 2's | candidate 3's]

        A block mask lets each candidate's tokens see the prompt, the shared tokens and their own
        earlier tokens only (positions restart for each candidate), so every candidate is scored
        exactly as if it were alone, and the prompt is run once for all K."""
        import torch
        from transformers.cache_utils import DynamicCache

        ids0, kv = prefix
        P, B, K, dev = len(ids0), len(parts), len(self.names), self.model.device
        rows, segs, offs, plan = [], [], [], []
        for head, conts in parts:
            c = next((i for i in range(min(map(len, conts))) if len({t[i] for t in conts}) > 1),
                     min(map(len, conts)))
            c = min(c, min(map(len, conts)) - 1)       # every candidate keeps at least one own token
            shared = head[P:] + conts[0][:c]
            row, seg, off = list(shared), [-1] * len(shared), list(range(len(shared)))
            starts = []
            for a, t in enumerate(conts):
                starts.append(len(row))
                row += t[c:]
                seg += [a] * (len(t) - c)
                off += range(len(shared), len(shared) + len(t) - c)
            rows.append(row)
            segs.append(seg)
            offs.append(off)
            plan.append((len(shared), c, starts, [len(t) - c for t in conts]))
        W = max(map(len, rows))
        ids = torch.full((B, W), self.pad_id, dtype=torch.long)
        seg = torch.full((B, W), -2, dtype=torch.long)          # -2 padding, -1 shared, a: candidate a
        off = torch.zeros((B, W), dtype=torch.long)
        for i, (r, sg, of) in enumerate(zip(rows, segs, offs)):
            ids[i, W - len(r):] = torch.tensor(r)
            seg[i, W - len(r):] = torch.tensor(sg)
            off[i, W - len(r):] = torch.tensor(of)
        ids, seg, off = ids.to(dev), seg.to(dev), off.to(dev)
        j = torch.arange(W, device=dev)
        causal = j[None, :, None] >= j[None, None, :]                       # (1, q, k)
        sq, sk = seg[:, :, None], seg[:, None, :]
        allowed = causal & (sk != -2) & ((sk == -1) | (sk == sq))
        allowed = torch.cat([torch.ones(B, W, P, dtype=torch.bool, device=dev), allowed], 2)
        cache = DynamicCache(ddp_cache_data=[(k.expand(B, -1, -1, -1).contiguous(), v.expand(B, -1, -1, -1).contiguous())
                                             for k, v in kv], config=self.model.config)
        keep = max(c + sum(n) for _, c, _, n in plan) + 1
        with torch.inference_mode():
            logits = self.model(input_ids=ids, attention_mask=self._mask(allowed), position_ids=P + off,
                                logits_to_keep=keep, **{_CACHE_ARG: cache}).logits
        logp = torch.log_softmax(logits.float(), dim=-1)                       # row index W - keep + t
        base = W - keep
        q_rows, q_pos, q_tok, q_cand = [], [], [], []                           # (row, kept pos, token, candidate)
        for i, (n_shared, c, starts, lens) in enumerate(plan):
            start = W - len(rows[i])                                            # the row's left padding
            last_shared = start + n_shared - 1
            for t in range(c):                                                  # shared response tokens: all K
                at = start + n_shared - c + t
                for a in range(K):
                    q_rows.append(i), q_pos.append(at - 1 - base), q_tok.append(rows[i][at - start]), q_cand.append(a)
            for a in range(K):
                s0 = start + starts[a]
                q_rows.append(i), q_pos.append(last_shared - base), q_tok.append(rows[i][starts[a]]), q_cand.append(a)
                for t in range(1, lens[a]):
                    q_rows.append(i), q_pos.append(s0 + t - 1 - base), q_tok.append(rows[i][starts[a] + t])
                    q_cand.append(a)
        rr = torch.tensor(q_rows, device=dev)
        vals = logp[rr, torch.tensor(q_pos, device=dev), torch.tensor(q_tok, device=dev)].double().cpu()
        scores = torch.zeros(B * K, dtype=torch.float64)
        scores.index_add_(0, torch.tensor(q_rows) * K + torch.tensor(q_cand), vals)
        return scores.view(B, K).tolist()

    def score_full(self, prompts: Sequence[list[dict[str, str]]]) -> list[list[float]]:
        """The same log-likelihoods the plain way: one forward pass over len(prompts) x K full
        sequences (prompt + response), left-padded; only the last positions' logits are kept."""
        import torch

        seqs, spans = [], []
        for p, got in zip(prompts, self._tokenize_for_scoring(prompts)):
            if got is None:       # tokenization merges across the boundary: score the full texts
                head = self.tokenizer(self._prefix(p), add_special_tokens=False)["input_ids"]
                for a in self.names:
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
        return [scores[k:k + len(self.names)] for k in range(0, len(scores), len(self.names))]


def _buckets(lengths: list[int], spread: float = 1.2, slack: int = 8) -> list[list[int]]:
    """Indices grouped by length (ascending), a group's longest at most spread x its shortest + slack:
    padding costs attention over the whole padded width, a group costs one more forward pass."""
    order = sorted(range(len(lengths)), key=lengths.__getitem__)
    groups: list[list[int]] = []
    for i in order:
        if groups and lengths[i] <= spread * lengths[groups[-1][0]] + slack:
            groups[-1].append(i)
        else:
            groups.append([i])
    return groups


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
