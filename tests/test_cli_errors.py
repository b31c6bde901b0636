"""User errors on the command line: one line on stderr naming what to change, exit code 2,
never a traceback; and ``params --table`` prints the schema's table. All in this process
(``quadpayload.bridge.cli.main``), none waits for a vehicle."""

from __future__ import annotations

import pytest

from quadpayload.bridge.cli import main
from quadpayload.firmware_params.schema import render_markdown_table


def _error(capsys, argv: list[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err
    lines = [line for line in err.splitlines() if "error" in line]
    assert len(lines) == 1, err
    return lines[0]


def _key(tmp_path, mode: int) -> str:
    path = tmp_path / "key"
    path.write_text("correct horse battery staple\n")
    path.chmod(mode)
    return str(path)


def test_fly_refuses_a_signing_key_others_can_read(tmp_path, capsys):
    key = _key(tmp_path, 0o644)
    line = _error(capsys, ["fly", "--signing-key", key, "--heartbeat-timeout", "0.1"])
    assert "quadpayload fly: error:" in line and key in line and "chmod 600" in line


def test_fly_refuses_a_signing_key_it_cannot_read(tmp_path, capsys):
    line = _error(capsys, ["fly", "--signing-key", str(tmp_path), "--heartbeat-timeout", "0.1"])
    assert str(tmp_path) in line


@pytest.mark.parametrize("url", ["bogus:xx", "udpin:127.0.0.1:notaport"])
def test_fly_refuses_a_connection_string_it_cannot_open(url, capsys):
    line = _error(capsys, ["fly", "--connect", url, "--heartbeat-timeout", "0.1"])
    assert "cannot open MAVLink connection" in line and url in line


def test_fly_without_a_vehicle_gives_up_after_its_heartbeat_timeout(capsys):
    line = _error(capsys, ["fly", "--connect", "udpin:127.0.0.1:0", "--heartbeat-timeout", "0.2"])
    assert "no vehicle heartbeat within 0.2 s" in line


def test_synth_takes_either_gamma_or_min_gamma(capsys, tmp_path):
    with pytest.raises(SystemExit) as info:  # argparse's own usage error: exit 2
        main(["synth", "--design", "mixed", "--min-gamma", "--gamma", "1",
              "-o", str(tmp_path / "g.json")])  # fmt: skip
    assert info.value.code == 2
    assert "not allowed with argument" in capsys.readouterr().err
    assert not (tmp_path / "g.json").exists()


def test_params_table_prints_the_schema_table(capsys):
    assert main(["params", "--table"]) == 0
    assert capsys.readouterr().out.strip() == render_markdown_table().strip()


def test_params_checks_a_broken_file_in_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.params"
    bad.write_text("1\t1\tQP_MASS_PAY\tlots\t9\n")
    line = _error(capsys, ["params", str(bad)])
    assert str(bad) in line and "QP_MASS_PAY" in line
