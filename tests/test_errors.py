"""``uav_torchrl.errors.first_line``: the one-line summary of an error in log messages."""
from uav_torchrl.errors import first_line


def test_first_line_keeps_the_type_and_the_first_line_cut_at_the_limit():
    assert first_line(ValueError("bad\nmore")) == "ValueError: bad"
    assert first_line(RuntimeError("x" * 300)) == "RuntimeError: " + "x" * 200
    assert first_line(RuntimeError("abcdef"), limit=3) == "RuntimeError: abc"
    assert first_line(KeyError()) == "KeyError: "
