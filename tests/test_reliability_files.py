"""Bad files and arguments: every malformed ``.params``, design and mission file of the corpus
(tests/corpus/, expected error fragments in tests/corpus/expected.json) gets one clear line
naming the file (and the line and field where the format has them); nothing is overwritten.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest

from quadpayload.firmware_params import Airframe, QuadPayloadError, read_params
from quadpayload.firmware_params.paramfile import atomic_write_text
from tests.bridge_harness import ROOT, cli, free_udp_port

CORPUS = Path(__file__).parent / "corpus"
EXPECTED: dict[str, dict] = json.loads((CORPUS / "expected.json").read_text())


def _load(kind: str, path: Path) -> object:
    """What the CLI does with the file before anything else."""
    if kind == "params":
        return Airframe.from_params(read_params(path).params)
    if kind == "design":
        from quadpayload.bridge.control.design import load_design_config

        return load_design_config(path)
    from quadpayload.bridge.flight.mission import MissionSpec

    return MissionSpec.from_arg(str(path))


def _cases():
    for name, case in sorted(EXPECTED.items()):
        marks = [pytest.mark.xfail(strict=True, reason=case["xfail"])] if "xfail" in case else []
        yield pytest.param(name, case, marks=marks, id=name)


def test_the_corpus_has_at_least_10_cases_of_each_kind_and_30_in_all():
    kinds = Counter(c["kind"] for c in EXPECTED.values())
    assert set(kinds) == {"params", "design", "mission"}
    assert min(kinds.values()) >= 10, kinds
    assert sum(kinds.values()) >= 30
    assert all((CORPUS / name).is_file() for name in EXPECTED)
    # every file of the corpus is a case, named for its kind (p.., d.., m..)
    files = {p.name for p in CORPUS.iterdir() if p.name != "expected.json"}
    assert files == set(EXPECTED)
    assert all(name[0] == EXPECTED[name]["kind"][0] for name in EXPECTED)


@pytest.mark.parametrize("name, case", list(_cases()))
def test_each_malformed_file_gets_one_clear_line_and_is_left_as_it_was(name, case):
    path = CORPUS / name
    before = hashlib.sha256(path.read_bytes()).hexdigest()
    with pytest.raises(QuadPayloadError) as info:
        _load(case["kind"], path)
    message = str(info.value)
    assert "\n" not in message.strip(), f"more than one line: {message!r}"
    for fragment in case["fragments"]:
        assert fragment in message, f"{fragment!r} not in {message!r}"
    assert hashlib.sha256(path.read_bytes()).hexdigest() == before


@pytest.mark.parametrize(
    "args",
    [
        ("params", str(CORPUS / "p08_duplicate.params")),
        ("fly", "--mission", str(CORPUS / "m03_unknown_key.json"), "--connect",
         "udpin:127.0.0.1:{port}", "--heartbeat-timeout", "1"),
        ("sim", "--params", str(CORPUS / "p03_nan.params"), "--duration", "0.1"),
    ],
    ids=["params", "fly", "sim"],
)  # fmt: skip
def test_the_cli_prints_one_line_and_exits_2(args):
    args = [a.format(port=free_udp_port()) for a in args]
    res = subprocess.run(cli(*args), capture_output=True, text=True, timeout=60, cwd=ROOT)
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert res.returncode == 2, res.stderr
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    assert Path(args[-1] if args[0] == "params" else args[args.index(next(
        a for a in args if a.startswith(str(CORPUS))))]).name in lines[0]  # fmt: skip


# Regression: a bad mission value used to give a traceback from fly (fixed in
# bridge/flight/mission.py).
def test_the_cli_refuses_a_bad_mission_offset_in_one_line():
    res = subprocess.run(cli("fly", "--mission", str(CORPUS / "m07_offset_string.json"),
                             "--connect", f"udpin:127.0.0.1:{free_udp_port()}",
                             "--heartbeat-timeout", "1"),
                         capture_output=True, text=True, timeout=60, cwd=ROOT)  # fmt: skip
    assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr[-500:]


# ---------------------------------------------------------------------------- atomic writes
_WRITER = """
import sys
from quadpayload.firmware_params.paramfile import atomic_write_text
path, n = sys.argv[1], int(sys.argv[2])
i = 0
atomic_write_text(path, "generation 1\\n" * n)
print("ready", flush=True)
while True:
    i += 1
    atomic_write_text(path, (f"generation {i}\\n" * n))
"""


def _kill_writer_trials(tmp_path: Path, trials: int, rng_seed: int = 0) -> list[str]:
    """Kill a process rewriting a file in a loop at random moments; return the first lines."""
    import random

    rng = random.Random(rng_seed)
    target = tmp_path / "file.params"
    atomic_write_text(target, "generation 0\n" * 20000)
    firsts = []
    for _ in range(trials):
        proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(target), "20000"], cwd=ROOT,
                                stdout=subprocess.PIPE, text=True)  # fmt: skip
        try:
            assert proc.stdout.readline().strip() == "ready"
            time.sleep(0.3 + rng.random() * 0.4)
        finally:
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=10)
            proc.stdout.close()
        lines = target.read_text().splitlines()
        assert len(lines) == 20000 and len(set(lines)) == 1, "a torn file"
        firsts.append(lines[0])
    return firsts


def test_a_writer_killed_mid_write_leaves_the_old_file_or_the_new_one(tmp_path):
    firsts = _kill_writer_trials(tmp_path, 5)
    assert all(f != "generation 0" for f in firsts)  # the writer did get to write


def test_an_atomic_write_that_fails_leaves_the_original(tmp_path):
    target = tmp_path / "keep.params"
    target.write_text("original\n")

    with pytest.raises(TypeError):
        atomic_write_text(target, b"not text")  # type: ignore[arg-type]
    assert target.read_text() == "original\n"
    assert [p.name for p in tmp_path.iterdir()] == ["keep.params"], "a temporary file remained"


# Regression: atomic_write_text used to leave every rewritten file at mkstemp's 0600.
def test_an_atomic_rewrite_keeps_the_file_mode(tmp_path):
    target = tmp_path / "shared.params"
    target.write_text("v1\n")
    target.chmod(0o644)
    atomic_write_text(target, "v2\n")
    assert os.stat(target).st_mode & 0o777 == 0o644
