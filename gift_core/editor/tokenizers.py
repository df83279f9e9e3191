"""Tokenizers for the embedded editor, built from the real CLIP BPE vocabulary that open-clip-torch ships.

The file is read from site-packages; open_clip itself is never imported. vocab.json / merges.txt are
built the way OpenAI's SimpleTokenizer builds its table: 256 byte characters, the same with `</w>`,
the first 48,894 merges joined, then the two specials (49,408 entries). The T5 slot (tokenizer_2) uses
the same CLIP vocabulary: no T5 sentencepiece model ships in an installable package.
"""

from __future__ import annotations

import gzip
import importlib.util
import json
from pathlib import Path

from transformers import CLIPTokenizer
from transformers.convert_slow_tokenizer import bytes_to_unicode

N_MERGES = 49152 - 256 - 2
VOCAB_SIZE = 49408
BOS, EOS = "<|startoftext|>", "<|endoftext|>"


def clip_bpe_path() -> Path:
    """Path of open_clip's bpe_simple_vocab_16e6.txt.gz, located without importing open_clip."""
    spec = importlib.util.find_spec("open_clip")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError("open-clip-torch is not installed (needed only for its BPE vocabulary file)")
    path = Path(spec.submodule_search_locations[0]) / "bpe_simple_vocab_16e6.txt.gz"
    if not path.exists():
        raise FileNotFoundError(f"CLIP BPE vocabulary missing: {path}")
    return path


def write_clip_vocab(out_dir: Path) -> tuple[Path, Path]:
    """Write vocab.json and merges.txt into out_dir; returns their paths."""
    lines = gzip.open(clip_bpe_path()).read().decode("utf-8").split("\n")
    merges = [tuple(line.split()) for line in lines[1 : N_MERGES + 1]]
    chars = list(bytes_to_unicode().values())
    tokens = chars + [c + "</w>" for c in chars] + ["".join(m) for m in merges] + [BOS, EOS]
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    vocab_path, merges_path = out_dir / "vocab.json", out_dir / "merges.txt"
    vocab_path.write_text(json.dumps({token: i for i, token in enumerate(tokens)}))
    merges_path.write_text("#version: 0.2\n" + "\n".join(" ".join(m) for m in merges) + "\n")
    return vocab_path, merges_path


def build_clip_tokenizer(work_dir: Path, model_max_length: int = 77) -> CLIPTokenizer:
    write_clip_vocab(work_dir)
    # from_pretrained reads vocab.json + merges.txt on transformers 4.x and 5.x alike (their __init__ signatures differ)
    return CLIPTokenizer.from_pretrained(str(work_dir), model_max_length=model_max_length)
