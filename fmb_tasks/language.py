"""A closed-vocabulary tokenizer for the task's language instructions.

No pretrained text encoder can be downloaded, so policies learn an embedding of these token ids.
The vocabulary is every word the instruction generator can produce; anything else is an error,
not a silent <unk>, so a typo in a hand-written instruction is caught.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from fmb_tasks.splits import INSTRUCTION_TEMPLATES, PLATFORM_COLOURS, cup_instances

MAX_TOKENS = 16
PAD_ID = 0


@lru_cache(maxsize=1)
def vocabulary() -> tuple[str, ...]:
    words: set[str] = set()
    for template in INSTRUCTION_TEMPLATES:
        words.update(w for w in template.split() if not w.startswith("{"))
    words.update(PLATFORM_COLOURS)
    for distribution in ("train", "ood"):
        for _, params in cup_instances(distribution):
            words.update(params.display_name().split())
    return ("<pad>", *sorted(words))


def tokenize(text: str) -> np.ndarray:
    """Token ids of ``text``, padded with ``PAD_ID`` to ``MAX_TOKENS`` (int64)."""
    index = {word: i for i, word in enumerate(vocabulary())}
    words = text.lower().split()
    unknown = [w for w in words if w not in index]
    if unknown:
        raise ValueError(f"words {unknown} are not in the instruction vocabulary: "
                         f"{', '.join(vocabulary()[1:])}")
    if len(words) > MAX_TOKENS:
        raise ValueError(f"instruction has {len(words)} words, at most {MAX_TOKENS} allowed")
    ids = np.full(MAX_TOKENS, PAD_ID, dtype=np.int64)
    ids[: len(words)] = [index[w] for w in words]
    return ids
