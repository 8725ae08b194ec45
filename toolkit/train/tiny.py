"""A tiny random-initialised Qwen2 model and a tokenizer trained on the dataset's own text.

`build_tiny(dataset, spec, out_dir)` writes a regular Hugging Face model folder (config,
safetensors weights, generation config, tokenizer with a Qwen-style chat template), so the
training code loads it exactly as it loads `Qwen/Qwen2.5-Math-7B`: with
`AutoModelForCausalLM.from_pretrained(path)` and `AutoTokenizer.from_pretrained(path)`.
Same dataset text, spec and seed give the same files.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Iterable, Iterator

# Qwen2.5's chat markup: <|im_start|>role\ncontent<|im_end|>\n, and a generation prompt that
# opens the assistant turn. Prompt-then-completion renders as a prefix of the full conversation,
# which is what TRL's completion-only loss needs.
CHAT_TEMPLATE = (
    "{% for message in messages %}"
    "{{ '<|im_start|>' + message['role'] + '\n' + message['content'] + '<|im_end|>' + '\n' }}"
    "{% endfor %}"
    "{% if add_generation_prompt %}{{ '<|im_start|>assistant\n' }}{% endif %}"
)
PAD, BOS_TURN, EOS_TURN = "<|endoftext|>", "<|im_start|>", "<|im_end|>"
SPECIAL = [PAD, BOS_TURN, EOS_TURN]


def dataset_texts(dataset, columns: Iterable[str] = ("prompt", "completion")) -> Iterator[str]:
    """The text the tokenizer learns from: every message (role and content) of the given columns."""
    cols = [c for c in columns if c in dataset.column_names]
    for row in dataset.select_columns(cols):
        for c in cols:
            value = row[c]
            if isinstance(value, str):
                yield value
            else:
                for m in value or []:
                    yield f"{m['role']}\n{m['content']}"


def train_tokenizer(texts: Iterable[str], vocab_size: int):
    """A byte-level BPE tokenizer (any text encodes) with the chat template and Qwen's special tokens."""
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers
    from transformers import PreTrainedTokenizerFast

    tok = Tokenizer(models.BPE())
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(vocab_size=vocab_size, special_tokens=SPECIAL, show_progress=False,
                                  initial_alphabet=pre_tokenizers.ByteLevel.alphabet())
    tok.train_from_iterator(texts, trainer)
    return PreTrainedTokenizerFast(tokenizer_object=tok, eos_token=EOS_TURN, pad_token=PAD,
                                   chat_template=CHAT_TEMPLATE, model_max_length=1 << 30)


def tiny_key(spec, dataset) -> str:
    """What the tiny model depends on: its spec and the training text (the dataset fingerprint)."""
    fp = getattr(dataset, "_fingerprint", None) or str(len(dataset))
    blob = json.dumps({"spec": spec.model_dump(), "data": fp, "v": 1}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def build_tiny(dataset, spec, out_dir: str | os.PathLike) -> Path:
    """Build (or reuse, when `out_dir` already holds the same build) the tiny model and tokenizer."""
    import torch
    from transformers import GenerationConfig, Qwen2Config, Qwen2ForCausalLM

    out_dir = Path(out_dir)
    key = tiny_key(spec, dataset)
    stamp = out_dir / "tiny_build.json"
    if stamp.is_file() and json.loads(stamp.read_text()).get("key") == key:
        return out_dir

    rows = dataset if spec.tokenizer_samples is None else dataset.select(range(min(len(dataset),
                                                                                spec.tokenizer_samples)))
    tokenizer = train_tokenizer(dataset_texts(rows), spec.vocab_size)
    eos, pad = tokenizer.convert_tokens_to_ids(EOS_TURN), tokenizer.convert_tokens_to_ids(PAD)
    config = Qwen2Config(
        vocab_size=len(tokenizer), hidden_size=spec.hidden_size, intermediate_size=spec.intermediate_size,
        num_hidden_layers=spec.num_hidden_layers, num_attention_heads=spec.num_attention_heads,
        num_key_value_heads=spec.num_key_value_heads, max_position_embeddings=spec.max_position_embeddings,
        tie_word_embeddings=spec.tie_word_embeddings, bos_token_id=None, eos_token_id=eos, pad_token_id=pad,
        initializer_range=spec.initializer_range)
    torch.manual_seed(spec.seed)
    model = Qwen2ForCausalLM(config)
    if spec.embedding_std is not None:
        with torch.no_grad():
            model.get_input_embeddings().weight.normal_(0.0, spec.embedding_std)
    model.generation_config = GenerationConfig(eos_token_id=eos, pad_token_id=pad, do_sample=False)

    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out_dir.parent, prefix=f".{out_dir.name}."))
    try:
        model.save_pretrained(tmp)
        tokenizer.save_pretrained(tmp)
        (tmp / "tiny_build.json").write_text(json.dumps({"key": key, "spec": spec.model_dump(),
                                                         "parameters": model.num_parameters()}, indent=2))
        if out_dir.exists():
            shutil.rmtree(out_dir)
        os.replace(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir


__all__ = ["CHAT_TEMPLATE", "build_tiny", "dataset_texts", "train_tokenizer"]
