"""tools/gen_config_docs.py: one row per Config field, with the presets' values read from the code."""

import dataclasses
import importlib.util
from pathlib import Path

import pytest

from hybridlane.config import Config, preset

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def gen():
    spec = importlib.util.spec_from_file_location("gen_config_docs", ROOT / "tools" / "gen_config_docs.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _leaf_keys(obj, prefix=""):
    for f in dataclasses.fields(obj):
        name = f"{prefix}{f.name}"
        if f.metadata.get("section"):
            yield from _leaf_keys(getattr(obj, f.name), name + ".")
        else:
            yield name


def _rows(text):
    """{key: [cells]} of every table row whose first cell is a `key`."""
    rows = {}
    for line in text.splitlines():
        if line.startswith("| `"):
            cells = [c.strip() for c in line.strip("|").split(" | ")]
            rows[cells[0].strip("`")] = cells
    return rows


def test_every_field_has_exactly_one_row(gen):
    rows = _rows(gen.render())
    keys = list(_leaf_keys(Config()))
    assert sorted(rows) == sorted(keys)


def test_rows_carry_both_presets_and_mark_departures(gen):
    rows = _rows(gen.render())
    paper, default = Config(), preset("default")
    for key, cells in rows.items():
        section, _, name = key.rpartition(".")
        p, d = paper, default
        for part in section.split("."):
            p, d = getattr(p, part), getattr(d, part)
        p, d = getattr(p, name), getattr(d, name)
        assert cells[2] == gen._format_value(p), key
        expected = gen._format_value(d) if d == p else f"**{gen._format_value(d)}**"
        assert cells[3] == expected, key
    # one known departure and one known paper value, spelled out
    assert rows["dynamics.decision_steps"][2:4] == ["`1`", "**`5`**"]
    assert rows["reward.delta_2"][2:5] == ["`14`", "`14`", "m"]


def test_ranges_and_choices(gen):
    assert gen._format_range({"lo": 0.0, "lo_open": True}) == "> 0"
    assert gen._format_range({"lo": 0.0, "hi": 1.0}) == "0 <= v <= 1"
    assert gen._format_range({"hi": 0.0}) == "<= 0"
    assert gen._format_range({"hi": 0.0, "hi_open": True}) == "< 0"  # reward.bound
    assert gen._format_range({"lo": 0.0, "hi": 1.0, "hi_open": True}) == "0 <= v < 1"
    assert gen._format_range({"choices": ("sign", "speed")}) == '`"sign"`, `"speed"`'
    assert gen._cell("a|b\nc") == "a\\|b c"


def test_check_mode_detects_a_stale_file(gen, tmp_path):
    out = tmp_path / "configuration.md"
    assert gen.main(["--out", str(out)]) == 0
    assert gen.main(["--check", "--out", str(out)]) == 0
    out.write_text(out.read_text() + "stale\n")
    assert gen.main(["--check", "--out", str(out)]) == 1


def test_consistency_rules_are_read_from_the_code(gen):
    messages = gen._consistency_messages()
    keys = set(_leaf_keys(Config()))
    assert messages, "no ConfigError found in _check_consistency"
    for message in messages:  # each names the field it is about
        assert message.split()[0] in keys, message
    assert all(f"- {m.strip()}" in gen.render() for m in messages)
