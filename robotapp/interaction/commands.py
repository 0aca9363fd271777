"""Recognised text -> a command. Only whole phrases of the command set count."""
from __future__ import annotations

from dataclasses import dataclass

MIN_CONFIDENCE = 0.5

# command name -> phrases (lower case, words separated by single spaces)
PHRASES: dict[str, tuple[str, ...]] = {
    "go": ("go", "start", "go on", "let's go", "lets go", "forward", "go ahead", "continue", "walk"),
    "stop": ("stop", "halt", "stop now", "stand still"),
    "wait": ("wait", "hold on", "pause", "wait here"),
    "faster": ("faster", "speed up", "go faster", "quicker"),
    "slower": ("slower", "slow down", "go slower"),
    "turn_left": ("turn left", "go left", "left"),
    "turn_right": ("turn right", "go right", "right"),
    "turn_around": ("turn around", "go back", "about turn"),
    "corridor_mode": ("corridor mode", "corridor"),
    "free_mode": ("free mode", "open mode", "free"),
    "where_am_i": ("where am i", "where are we"),
    "why_stop": ("why did we stop", "why stop", "why did you stop"),
    "battery": ("battery", "battery level", "how much battery"),
    "repeat": ("repeat", "say again", "say that again", "what did you say"),
    "louder": ("louder", "speak up", "volume up"),
    "quieter": ("quieter", "volume down", "speak softer"),
    "help": ("help", "what can i say"),
}
_BY_PHRASE = {phrase: name for name, phrases in PHRASES.items() for phrase in phrases}


@dataclass(frozen=True)
class Command:
    name: str
    text: str
    confidence: float


def normalise(text: str) -> str:
    return " ".join("".join(ch for ch in text.lower() if ch.isalpha() or ch in " '").split())


def parse_command(text: str, confidence: float, min_confidence: float = MIN_CONFIDENCE) -> Command | None:
    """The command of a whole phrase, or None for anything else or a low-confidence hypothesis."""
    if confidence < min_confidence:
        return None
    name = _BY_PHRASE.get(normalise(text))
    return None if name is None else Command(name, normalise(text), confidence)
