"""Seed ranges: demos and evaluation never share an episode seed."""

from __future__ import annotations

DEMO_SEED_END = 1_000_000  # demo seeds live in [0, DEMO_SEED_END)
EVAL_SEED_START = DEMO_SEED_END  # evaluation seeds start here (held out from every demo)


def check_demo_seeds(first: int, count: int) -> None:
    """Raise ValueError if seeds [first, first + count) leave the demo range."""
    if first < 0 or first + count > DEMO_SEED_END:
        raise ValueError(
            f"demo seeds [{first}, {first + count}) leave the demo range [0, {DEMO_SEED_END}); "
            f"seeds from {EVAL_SEED_START} on are held out for evaluation. Choose a smaller --seed."
        )
