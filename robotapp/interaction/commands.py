"""Recognised text -> a command. Only whole phrases of the command set count.

PHRASES is the one source of the command set: the recogniser's grammar is built from it
(grammar_phrases), and parse_command maps a decoded phrase back to its command.
"""
from __future__ import annotations

from dataclasses import dataclass

# Default of InteractionConfig.min_confidence. The recogniser's confidence is a logistic of a
# likelihood ratio (hal/linux/speech/recognizer.py) whose centre was set on the tune voices so
# that 0.5 accepts at most ~5 % of out-of-vocabulary phrases there (hal/linux/speech/README.md).
MIN_CONFIDENCE = 0.5

# command name -> phrases (lower case, words separated by single spaces). Synonyms are what
# a person would say; guide-dog handlers use bare "left", "right", "forward".
# Not go synonyms, for safety: "go on" and "move on" are near-homophones of "hold on" (wait),
# and the recogniser heard "stand still" (stop) as "continue"; with the three, 21 of 108 stop
# and wait utterances of the tune voices had a go phrase as best path, without them 7
# (hal/linux/speech/README.md, "Stop must not become go").
PHRASES: dict[str, tuple[str, ...]] = {
    "go": ("go", "start", "let's go", "forward", "go ahead", "walk"),
    "stop": ("stop", "halt", "stop now", "stand still"),
    "wait": ("wait", "hold on", "pause", "wait here", "one moment"),
    "faster": ("faster", "speed up", "go faster", "quicker"),
    "slower": ("slower", "slow down", "go slower", "not so fast"),
    "turn_left": ("turn left", "go left", "left"),
    "turn_right": ("turn right", "go right", "right"),
    "turn_around": ("turn around", "go back", "about turn", "turn back"),
    "corridor_mode": ("corridor mode", "corridor", "follow the corridor", "hallway mode"),
    "free_mode": ("free mode", "open mode", "open space", "normal mode"),
    "where_am_i": ("where am i", "where are we", "where are we now", "position"),
    "why_stop": ("why did we stop", "why stop", "why did you stop", "why are we stopped", "what happened"),
    "battery": ("battery", "battery level", "how much battery", "battery status"),
    "repeat": ("repeat", "say again", "say that again", "what did you say", "pardon", "repeat that"),
    "louder": ("louder", "speak up", "volume up", "speak louder"),
    "quieter": ("quieter", "volume down", "speak softer", "softer", "speak quieter"),
    "help": ("help", "what can i say", "commands"),
}


def normalise(text: str) -> str:
    """Lower case, letters and single spaces only; "let's" and "lets" are one word."""
    text = text.lower().replace("'", "")
    return " ".join("".join(ch if ch.isalpha() else " " for ch in text).split())


_BY_PHRASE = {normalise(phrase): name for name, phrases in PHRASES.items() for phrase in phrases}
if len(_BY_PHRASE) != sum(len(p) for p in PHRASES.values()):
    raise RuntimeError("a phrase belongs to two commands")   # would make parsing ambiguous


@dataclass(frozen=True)
class Command:
    name: str
    text: str
    confidence: float


def grammar_phrases() -> tuple[str, ...]:
    """Every phrase of the command set, normalised as the recogniser's dictionary spells it."""
    return tuple(sorted(_BY_PHRASE))


def parse_command(text: str, confidence: float, min_confidence: float = MIN_CONFIDENCE) -> Command | None:
    """The command of a whole phrase, or None for anything else or a low-confidence hypothesis."""
    if confidence < min_confidence:
        return None
    phrase = normalise(text)
    name = _BY_PHRASE.get(phrase)
    return None if name is None else Command(name, phrase, confidence)
