"""protocol/SPEC.md against the code: every reason, joint, scheme and command it must document."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from motionwords.protocol import errors, fields, osc, rigs, wire
from motionwords.protocol.messages import CONTROL_COMMANDS, PROTOCOL_VERSION

ROOT = Path(__file__).resolve().parents[2]
SPEC = (ROOT / "protocol" / "SPEC.md").read_text(encoding="utf-8")
# The first cell of every table row: "| `name` |" -> name (several names may share a row).
ROW_KEYS = {name for row in re.findall(r"^\|([^|\n]+)\|", SPEC, flags=re.M)
            for name in re.findall(r"`([a-z_0-9/<>]+)`", row)}


def test_spec_title_is_this_protocol_version():
    assert SPEC.startswith(f"# motionwords wire protocol {PROTOCOL_VERSION}\n")
    assert f"**{PROTOCOL_VERSION}**" in SPEC  # a change-log entry


def test_decoder_reasons_are_in_the_one_registry():
    assert set(wire.REASONS) <= set(errors.DROP_REASONS)
    assert set(osc.REASONS) <= set(errors.DROP_REASONS)
    assert len(set(wire.REASONS)) == len(wire.REASONS)


@pytest.mark.parametrize("reason", [*errors.DROP_REASONS, *errors.CONTROL_REASONS])
def test_every_reason_has_a_spec_table_row(reason):
    assert reason in ROW_KEYS, f"SPEC.md has no table row for reason {reason!r}"


def test_every_reason_raised_or_counted_in_the_code_is_registered():
    # A static scan of protocol/ and daemon/: reason="x" and drops["x"] literals.
    registered = set(errors.DROP_REASONS) | set(errors.CONTROL_REASONS)
    found: dict[str, str] = {}
    for path in [*(ROOT / "protocol").glob("*.py"), *(ROOT / "daemon").rglob("*.py")]:
        text = path.read_text(encoding="utf-8")
        for pattern in (r'reason="([a-z_]+)"', r'drops\["([a-z_]+)"\]'):
            for name in re.findall(pattern, text):
                found.setdefault(name, path.name)
    unregistered = {name: where for name, where in found.items() if name not in registered}
    assert not unregistered, f"reasons used but not in errors.DROP_REASONS/CONTROL_REASONS: {unregistered}"


def test_canonical_joint_table_matches_rigs():
    rows = dict(re.findall(r"\|\s*(\d+)\s*\|\s*`([a-z_]+)`", SPEC))
    assert [rows[str(i)] for i in range(len(rigs.CANONICAL_JOINTS))] == list(rigs.CANONICAL_JOINTS)


@pytest.mark.parametrize("scheme", list(rigs.SCHEMES))
def test_every_naming_scheme_is_listed_with_its_names(scheme):
    row = re.search(rf"^\| `{scheme}`\s*\|([^|\n]+)\|", SPEC, flags=re.M)
    assert row is not None, scheme
    names = [n.strip() for n in re.sub(r"\(.*?\)", "", row[1]).split(",")]
    assert names == list(rigs.SCHEMES[scheme])


def test_every_control_command_is_documented():
    assert set(CONTROL_COMMANDS) <= ROW_KEYS


@pytest.mark.parametrize("topic", [wire.FRAME_TOPIC_PREFIX, wire.RANK_TOPIC_PREFIX, wire.EVENT_TOPIC_PREFIX,
                                   wire.STATUS_TOPIC, wire.SKELETON_TOPIC_PREFIX])
def test_every_topic_is_in_the_framing_section(topic):
    assert f'b"{topic.decode()}"' in SPEC


def test_printable_is_exactly_the_code_points_spec_section_2_lists():
    for text in ("U+0000–U+001F", "U+007F–U+009F", "U+2028", "U+2029", "U+D800–U+DFFF"):
        assert text in SPEC
    refused = {*range(0x00, 0x20), *range(0x7F, 0xA0), 0x2028, 0x2029, *range(0xD800, 0xE000)}
    for cp in [*range(0x10000), 0x1F600, 0xE0001, 0xF0000, 0x10FFFF]:
        assert fields.is_printable(chr(cp)) == (cp not in refused), hex(cp)
