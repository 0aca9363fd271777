"""Fuzz: whatever the recogniser hypothesises (any text, any confidence) is a command of the
grammar or a counted rejection; it never raises and never invents a command."""
from __future__ import annotations

from hypothesis import given, settings, strategies as st

from robotapp.interaction.commands import PHRASES, normalise, parse_command

KNOWN = {name for name in PHRASES}
ALL_PHRASES = {normalise(p) for phrases in PHRASES.values() for p in phrases}


@given(text=st.text(max_size=60), confidence=st.floats(allow_nan=True, allow_infinity=True))
@settings(max_examples=500, deadline=None)
def test_any_hypothesis_is_a_command_or_rejected(text, confidence):
    cmd = parse_command(text, confidence)
    if cmd is not None:
        assert cmd.name in KNOWN and normalise(text) in ALL_PHRASES
        assert confidence == confidence and confidence >= 0   # NaN or negative confidence never passes


@given(phrase=st.sampled_from(sorted(ALL_PHRASES)), junk=st.text(alphabet="abcdefgh ", min_size=1, max_size=12))
@settings(max_examples=200, deadline=None)
def test_a_phrase_with_extra_words_is_not_a_command(phrase, junk):
    text = f"{phrase} {junk}"
    if normalise(text) not in ALL_PHRASES:
        assert parse_command(text, 0.99) is None
