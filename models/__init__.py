"""The shipped checkpoints (nN.pt) and their cards, as package data: `DIR` is this folder."""

from pathlib import Path

DIR = Path(__file__).resolve().parent
