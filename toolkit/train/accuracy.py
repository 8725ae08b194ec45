"""Action accuracy of a causal LM on a split: greedy generation and constrained scoring.

- generate: greedy decoding of at most `max_new_tokens` (the paper's 10), parsed with the
  reward spec's parser; correct when the parsed action is the label (the paper counts a
  response as correct if it contains the target action; ours also rejects two actions).
- score: the log-likelihood of each action's response (the target with its action word
  replaced), the most likely one wins; never unparseable.
"""

from __future__ import annotations

from collections import Counter
from typing import Any, Sequence


def _render(tokenizer, prompts: Sequence[list[dict]]) -> list[str]:
    return [tokenizer.apply_chat_template(p, tokenize=False, add_generation_prompt=True) for p in prompts]


def generate_texts(model, tokenizer, prompts: Sequence[list[dict]], max_new_tokens: int = 10,
                   batch_size: int = 32) -> list[str]:
    import torch

    out: list[str] = []
    pad = tokenizer.pad_token_id if tokenizer.pad_token_id is not None else tokenizer.eos_token_id
    for k in range(0, len(prompts), batch_size):
        texts = _render(tokenizer, prompts[k:k + batch_size])
        enc = tokenizer(texts, return_tensors="pt", padding=True, padding_side="left",
                        add_special_tokens=False).to(model.device)
        with torch.no_grad():
            ids = model.generate(**enc, max_new_tokens=max_new_tokens, do_sample=False, pad_token_id=pad,
                                 temperature=None, top_p=None, top_k=None)
        out += tokenizer.batch_decode(ids[:, enc["input_ids"].shape[1]:], skip_special_tokens=True)
    return out


def score_responses(model, tokenizer, prompts: Sequence[list[dict]], responses: Sequence[Sequence[str]],
                    batch_size: int = 32) -> list[list[float]]:
    """Sum of token log-probabilities of each candidate response after its prompt."""
    import torch

    seqs, spans, owner = [], [], []
    for n, (p, cands) in enumerate(zip(prompts, responses)):
        head = tokenizer(_render(tokenizer, [p])[0], add_special_tokens=False)["input_ids"]
        for c in cands:
            full = tokenizer.apply_chat_template(p + [{"role": "assistant", "content": c}], tokenize=False)
            ids = tokenizer(full, add_special_tokens=False)["input_ids"]
            start = next((i for i, (a, b) in enumerate(zip(head, ids)) if a != b), min(len(head), len(ids)))
            seqs.append(ids)
            spans.append(start)
            owner.append(n)
    pad = tokenizer.pad_token_id if tokenizer.pad_token_id is not None else tokenizer.eos_token_id
    scores: list[float] = []
    for k in range(0, len(seqs), batch_size):
        chunk = seqs[k:k + batch_size]
        width = max(map(len, chunk))
        ids = torch.full((len(chunk), width), pad, dtype=torch.long)
        mask = torch.zeros((len(chunk), width), dtype=torch.long)
        for i, s in enumerate(chunk):
            ids[i, :len(s)] = torch.tensor(s)
            mask[i, :len(s)] = 1
        with torch.no_grad():
            logits = model(input_ids=ids.to(model.device), attention_mask=mask.to(model.device)).logits.float()
        logp = torch.log_softmax(logits[:, :-1], dim=-1).gather(-1, ids[:, 1:, None].to(logits.device))[..., 0]
        for i, s in enumerate(chunk):
            start = max(1, spans[k + i])
            scores.append(float(logp[i, start - 1:len(s) - 1].sum()))
    out: list[list[float]] = [[] for _ in prompts]
    for n, s in zip(owner, scores):
        out[n].append(s)
    return out


def action_accuracy(model, tokenizer, dataset, parser, method: str = "both", batch_size: int = 32,
                    max_new_tokens: int = 10, max_samples: int | None = None,
                    weights: list[int] | None = None) -> dict[str, Any]:
    """Accuracy on rows with `prompt`, `action` and `target` columns; see the module doc.
    `weights`: the samples each row stands for (a deduplicated split's `count`)."""
    was_training = model.training
    model.eval()
    if max_samples is not None and max_samples < len(dataset):
        dataset = dataset.select(range(max_samples))
    prompts, labels, targets = list(dataset["prompt"]), list(dataset["action"]), list(dataset["target"])
    weights = [1] * len(labels) if weights is None else list(weights)[:len(labels)]
    counted: Counter = Counter()
    for y, w in zip(labels, weights):
        counted[y] += w
    result: dict[str, Any] = {"samples": sum(weights), "scored_rows": len(prompts), "labels": dict(counted)}
    try:
        if method in ("generate", "both"):
            texts = generate_texts(model, tokenizer, prompts, max_new_tokens, batch_size)
            parsed = [parser(t) for t in texts]
            result["generate"] = _summary(parsed, labels, weights)
            result["generate"]["examples"] = [{"completion": t, "parsed": a, "label": y}
                                              for t, a, y in list(zip(texts, parsed, labels))[:5]]
        if method in ("score", "both"):
            cands = [parser.responses(t) for t in targets]
            scores = score_responses(model, tokenizer, prompts, [list(c.values()) for c in cands], batch_size)
            picked = [list(c)[max(range(len(s)), key=s.__getitem__)] for c, s in zip(cands, scores)]
            result["score"] = _summary(picked, labels, weights)
            result["score"]["logprob_sum"] = sum(map(sum, scores))  # a fingerprint of the model's outputs
    finally:
        model.train(was_training)
    result["accuracy"] = result["generate" if method in ("generate", "both") else "score"]["accuracy"]
    return result


def _summary(predicted: list[str | None], labels: list[str], weights: list[int]) -> dict[str, Any]:
    n = max(1, sum(weights))
    confusion: dict[str, dict[str, int]] = {}
    for p, y, w in zip(predicted, labels, weights):
        row = confusion.setdefault(y, {})
        row[str(p)] = row.get(str(p), 0) + w
    return {"accuracy": sum(w * (p == y) for p, y, w in zip(predicted, labels, weights)) / n,
            "invalid_rate": sum(w * (p is None) for p, w in zip(predicted, weights)) / n, "confusion": confusion}


__all__ = ["action_accuracy", "generate_texts", "score_responses"]
