"""Counted nouns in messages: "1 round", "2 rounds" (never "1 rounds")."""

from __future__ import annotations

_IRREGULAR = {"repeat": "repeats", "body": "bodies", "policy": "policies"}


def plural(noun: str) -> str:
    return _IRREGULAR.get(noun, noun + ("es" if noun.endswith(("s", "x", "ch", "sh")) else "s"))


def count(n: int, noun: str) -> str:
    """`n` and `noun`, the noun in the plural unless n is exactly 1: count(1, "round") == "1 round"."""
    return f"{n:,} {noun if n == 1 else plural(noun)}"


def shape(rounds: int, designs: int, rewards: int, sep: str = "×") -> str:
    """A search's shape: "1 round × 1 design × 4 rewards"."""
    return f" {sep} ".join([count(rounds, "round"), count(designs, "design"), count(rewards, "reward")])
