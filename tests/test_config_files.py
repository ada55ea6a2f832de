"""Small config files (launch descriptions, training configs) are bounded before they are parsed."""

from __future__ import annotations

import os

import pytest

from bridge.config_files import MAX_CONFIG_BYTES, ConfigFileError, load_config


def test_only_a_small_regular_utf8_file_is_read(tmp_path):
    fifo = tmp_path / "fifo.yaml"
    os.mkfifo(fifo)
    with pytest.raises(ConfigFileError, match="fifo.yaml: the launch description is not a regular file"):
        load_config(fifo, "launch description")  # refused, never blocks on the empty pipe
    with pytest.raises(ConfigFileError, match="not a regular file"):
        load_config("/dev/zero", "launch description")  # never streams forever
    big = tmp_path / "big.yaml"
    big.write_text("a: 1\n" + "#" * MAX_CONFIG_BYTES)
    with pytest.raises(ConfigFileError, match=f"larger than {MAX_CONFIG_BYTES} bytes"):
        load_config(big, "launch description")
    latin = tmp_path / "latin.yaml"
    latin.write_bytes(b"a: caf\xe9\n")
    with pytest.raises(ConfigFileError, match="not UTF-8 text"):
        load_config(latin, "launch description")


def test_nesting_is_bounded_and_aliases_are_walked_once(tmp_path):
    deep = tmp_path / "deep.yaml"
    deep.write_text("a: " + "[" * 40 + "]" * 40 + "\n")
    with pytest.raises(ConfigFileError, match="deep.yaml: nested deeper than 32 levels"):
        load_config(deep, "launch description")
    very = tmp_path / "very.yaml"
    very.write_text("a: " + "[" * 5000 + "]" * 5000 + "\n")
    with pytest.raises(ConfigFileError, match="very.yaml"):
        load_config(very, "launch description")
    laughs = tmp_path / "laughs.yaml"  # nine levels of ten aliases each: 10**9 leaves if expanded
    lines = ["l0: &l0 [x, x, x, x, x, x, x, x, x, x]"]
    lines += [f"l{i}: &l{i} [{', '.join(['*l' + str(i - 1)] * 10)}]" for i in range(1, 10)]
    laughs.write_text("\n".join(lines) + "\n")
    assert len(load_config(laughs, "launch description")["l9"]) == 10  # shared, not copied


def test_the_commands_refuse_such_files_with_exit_2(tmp_path, capsys):
    from cosim.cli import main

    deep = tmp_path / "deep.yaml"
    deep.write_text("nodes: " + "[" * 40 + "]" * 40 + "\n")
    assert main(["robot", "preflight", "--launch", str(deep), "--timeout", "1"]) == 2
    assert "nested deeper than 32 levels" in capsys.readouterr().err
    assert (
        main(
            [
                "train",
                "--data",
                "x",
                "--policy",
                "dvdp_compact",
                "--config",
                str(deep),
                "--out",
                str(tmp_path / "t"),
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "deep.yaml: nested deeper than 32 levels" in err and "Traceback" not in err
