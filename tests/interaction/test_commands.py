from robotapp.interaction.commands import PHRASES, grammar_phrases, normalise, parse_command


def test_whole_phrases_only():
    assert parse_command("stop", 0.9).name == "stop"
    assert parse_command("Turn LEFT.", 0.9).name == "turn_left"
    assert parse_command("let's go", 0.9).name == "go"
    assert parse_command("lets go", 0.9).name == "go"
    assert parse_command("stop the music", 0.9) is None
    assert parse_command("why did", 0.9) is None         # a partial path of the grammar
    assert parse_command("", 0.9) is None


def test_low_confidence_rejected():
    assert parse_command("stop", 0.49, min_confidence=0.5) is None
    assert parse_command("stop", 0.5, min_confidence=0.5).name == "stop"


def test_every_required_command_has_synonyms():
    required = {"go", "stop", "wait", "faster", "slower", "turn_left", "turn_right", "turn_around",
                "corridor_mode", "free_mode", "where_am_i", "why_stop", "battery", "repeat", "louder",
                "quieter", "help"}
    assert required <= set(PHRASES)
    assert all(len(PHRASES[name]) >= 2 for name in required)


def test_grammar_phrases_parse_back_to_their_command():
    for phrase in grammar_phrases():
        assert phrase == normalise(phrase)
        assert parse_command(phrase, 1.0) is not None


def test_no_go_phrase_is_a_near_homophone_of_a_stop_or_wait_phrase():
    # removed for safety (hal/linux/speech/README.md): heard in place of hold on / stand still
    go = set(PHRASES["go"])
    assert not go & {"go on", "move on", "continue"}
    assert parse_command("continue", 1.0) is None
