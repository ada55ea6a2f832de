"""Property-based tests of the readers of untrusted input: message decoders and the scenario parser.

Each reader either accepts an input (and then what it promises holds) or refuses it with its own
error type; nothing else may escape. Examples are derandomized and bounded so the whole file
takes well under 30 s; ``python -m cosim.fuzz`` runs the same readers on millions of inputs.
"""

from __future__ import annotations

import json
import math
import struct

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bridge import messages as msgs
from cosim import fuzz
from cosim.scenario import FAULT_TYPES, ScenarioError, parse_scenario

BOUNDED = settings(
    max_examples=300,
    deadline=None,
    derandomize=True,  # the same examples on every run: CI failures reproduce
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

MESSAGE_SEEDS = [s for s in fuzz.message_seeds() if s.target == "messages"]
TICK_SEEDS = [s for s in fuzz.message_seeds() if s.target == "ticks"]
MESSAGE_TYPES = sorted({s.msgtype for s in MESSAGE_SEEDS})
SCENARIO_SEEDS = fuzz.scenario_seeds()


@st.composite
def mutated(draw, seeds: list[fuzz.Seed]) -> tuple[fuzz.Seed, bytes]:
    """A seed payload with byte edits, interesting 32-bit values, NaNs, truncation, extension."""
    seed = draw(st.sampled_from(seeds))
    buf = bytearray(seed.data)
    for _ in range(draw(st.integers(1, 6))):
        op = draw(st.sampled_from(["byte", "u32", "f64", "cut", "extend"]))
        if op == "byte" and buf:
            buf[draw(st.integers(0, len(buf) - 1))] = draw(st.integers(0, 255))
        elif op == "u32" and len(buf) >= 8:
            at = 4 + 4 * draw(st.integers(0, (len(buf) - 8) // 4))
            struct.pack_into("<I", buf, at, draw(st.sampled_from(fuzz.INTERESTING_U32)))
        elif op == "f64" and len(buf) >= 12:
            at = 4 + 8 * draw(st.integers(0, (len(buf) - 12) // 8))
            struct.pack_into("<d", buf, at, draw(st.sampled_from(fuzz.INTERESTING_F64)))
        elif op == "cut" and buf:
            del buf[draw(st.integers(0, len(buf) - 1)) :]
        elif op == "extend":
            buf += draw(st.binary(max_size=32))
    return seed, bytes(buf)


@BOUNDED
@given(mutated(MESSAGE_SEEDS), st.one_of(st.none(), st.sampled_from(MESSAGE_TYPES)))
def test_a_mutated_payload_is_decoded_or_refused_never_an_escape(case, other_type):
    seed, data = case
    # read_message raises on anything but a MessageError, and on an accepted message that breaks
    # what validation promises (finite pixels and points, nanosec < 10**9)
    fuzz.read_message(data, other_type or seed.msgtype)


@BOUNDED
@given(st.binary(max_size=256), st.sampled_from(MESSAGE_TYPES))
def test_arbitrary_bytes_are_refused_as_message_errors(data, msgtype):
    fuzz.read_message(b"\x00\x01\x00\x00" + data, msgtype)  # little-endian CDR header, then junk


@BOUNDED
@given(mutated(TICK_SEEDS))
def test_mutated_lockstep_control_messages_never_escape(case):
    seed, data = case
    fuzz.read_tick(data, seed.msgtype)


KEYS = st.text(alphabet="abcdefghijklmnopqrstuvwxyz_/0123456789", min_size=1, max_size=24)


@BOUNDED
@given(
    st.integers(0, 2**64 - 1),
    st.floats(0, 1e6, allow_nan=False),
    st.floats(0, 10, allow_nan=False),
    st.dictionaries(KEYS, st.integers(0, 2**32 - 1), max_size=6),
)
def test_tick_codec_round_trips(tick, stamp_s, dt, expected):
    got = msgs.decode_tick(msgs.encode_tick(tick, stamp_s, dt, expected))
    assert (got.tick, got.dt, got.expected) == (tick, dt, expected)
    assert got.stamp_s == pytest.approx(stamp_s, abs=1e-6)


# --- scenario parser ------------------------------------------------------------------------

YAML_TEXT = st.text(
    alphabet=st.one_of(
        st.sampled_from(list("abcnm: -[]{},&*!<>|'\"#%@`?\n\t.0123456789~=")), st.characters()
    ),
    max_size=200,
)


def _check_error(e: ScenarioError, text: str, source: str) -> None:
    assert str(e).startswith(source), str(e)
    assert e.line is None or 1 <= e.line <= text.count("\n") + 2, str(e)


@BOUNDED
@given(YAML_TEXT)
def test_arbitrary_text_is_parsed_or_refused_with_a_located_error(text):
    try:
        parse_scenario(text, "gen.yaml")
    except ScenarioError as e:
        _check_error(e, text, "gen.yaml")


@BOUNDED
@given(
    st.sampled_from(SCENARIO_SEEDS),
    st.lists(st.tuples(st.floats(0, 1), st.sampled_from(fuzz.YAML_TOKENS)), min_size=1, max_size=5),
)
def test_shipped_scenarios_with_yaml_tokens_inserted_never_escape(seed, insertions):
    text = seed.data.decode()
    for where, token in insertions:
        at = int(where * len(text))
        text = text[:at] + token + text[at:]
    try:
        parse_scenario(text, seed.name)
    except ScenarioError as e:
        _check_error(e, text, seed.name)


FIELD_NAMES = ["name", "seed", "episodes", "mode", "world", "scene", "robot", "namespace", "policy"]
FIELD_NAMES += ["policy_args", "faults", "pass", "at_s", "duration_s", *FAULT_TYPES, "key", "kill"]
PLAIN = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(2**70), 2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=20),
)
TREES = st.recursive(
    PLAIN,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4),
        st.dictionaries(st.one_of(st.sampled_from(FIELD_NAMES), st.text(max_size=8)), inner, max_size=5),
    ),
    max_leaves=30,
)


@pytest.mark.integration
@BOUNDED
@given(st.dictionaries(st.sampled_from(FIELD_NAMES), TREES, max_size=8))
def test_documents_of_any_shape_are_parsed_or_refused_with_a_located_error(doc):
    text = yaml.safe_dump(doc)
    try:
        parse_scenario(text, "tree.yaml")
    except ScenarioError as e:
        _check_error(e, text, "tree.yaml")


NUMERIC_FIELDS = [
    (kind, f.name, f.metadata)
    for kind, cls in FAULT_TYPES.items()
    for f in cls.__dataclass_fields__.values()
    if f.metadata.get("kind") == "float" and f.metadata["lo"] is not None and f.metadata["hi"] is not None
]
REQUIRED = {"link": {"key": "scout/cmd_vel"}, "node": {"kill": "world"}, "obstacle": {"path_fraction": 0.5}}


@BOUNDED
@given(st.sampled_from(NUMERIC_FIELDS), st.floats(-1e4, 1e4) | st.sampled_from([math.nan, math.inf]))
def test_a_fault_number_is_accepted_exactly_inside_its_range(spec, value):
    kind, name, meta = spec
    params = {**REQUIRED.get(kind, {}), name: value}
    if kind == "obstacle" and name in ("x_m", "y_m"):
        params = {"x_m": 0.0, "y_m": 0.0, name: value}
    text = yaml.safe_dump({"name": "x", "faults": [{kind: params}]})
    inside = math.isfinite(value) and meta["lo"] <= value <= meta["hi"]
    inside = inside and not (meta["lo_open"] and value == meta["lo"])
    try:
        s = parse_scenario(text, "n.yaml")
    except ScenarioError as e:
        assert not inside, str(e)
        assert e.field == f"faults[0].{kind}.{name}", str(e)
    else:
        assert inside and getattr(s.faults[0].params, name) == value


# --- the long-running fuzzer (python -m cosim.fuzz) ------------------------------------------


def test_the_fuzzer_reports_an_escape_saves_the_input_and_exits_1(tmp_path, monkeypatch, capsys):
    real = msgs.decode

    def decode_with_a_bug(data, msgtype):
        if msgtype == msgs.TWIST and len(data) > 52:  # an extended Twist trips the planted bug
            raise IndexError("planted")
        return real(data, msgtype)

    monkeypatch.setattr(fuzz.msgs, "decode", decode_with_a_bug)
    rc = fuzz.main(
        ["--inputs", "3000", "--seed", "1", "--no-progress", "--json", "--save-dir", str(tmp_path)]
    )
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 1 and report["escapes"] > 0 and report["inputs"] == 3000
    assert list(report["escape_kinds"]) == [
        k for k in report["escape_kinds"] if k.startswith("IndexError at")
    ]
    saved = sorted(tmp_path.glob("escape-*.bin"))
    assert len(saved) == len(report["escape_kinds"])
    with pytest.raises(IndexError):  # the saved input reproduces the escape
        fuzz.read_message(saved[0].read_bytes(), msgs.TWIST)


@pytest.mark.integration
def test_the_fuzzer_finds_no_escape_in_the_real_readers(capsys):
    rc = fuzz.main(["--inputs", "2000", "--seed", "2", "--no-progress", "--json", "--target", "all"])
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 0 and report["escapes"] == 0
    assert set(report["per_target"]) == {"messages", "ticks", "scenario"}
    assert 0 < report["accepted"] < report["inputs"]  # mutations both pass and fail validation
