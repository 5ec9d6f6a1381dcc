"""`exoconsole serve` refuses bad input with a message and exit code 2, starting nothing."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from console.dashboard import FORM_FIELDS, participant_problems


def _serve(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "console.cli", "serve", *args], capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize("args, says", [
    (("--participant-port", "70000"), "--participant-port 70000"),
    (("--participant-port", "8090", "--operator-port", "8090"), "two ports"),
    (("--rig", "serial"), "--rig serial needs --port"),
    (("--port", "/dev/ttyACM0"), "only with --rig serial"),
    (("--rig", "can"), "invalid choice"),
])  # fmt: skip
def test_bad_input_exits_2_with_a_message(args, says):
    r = _serve(*args)
    assert r.returncode == 2, r.stderr
    assert says in r.stderr and "Traceback" not in r.stderr


def test_out_must_be_a_folder(tmp_path: Path):
    f = tmp_path / "file"
    f.write_text("x")
    r = _serve("--out", str(f), "--participant-port", "0", "--operator-port", "0")
    assert r.returncode == 2 and "not a folder" in r.stderr


def test_participant_form_problems_are_filed_under_their_field():
    form = {k: v[2] for k, v in FORM_FIELDS.items()}
    form.update(id="P03", height_m=7.0, body_mass_kg=-1.0)
    info, by_field, other = participant_problems(form)
    assert info is None and set(by_field) == {"height_m", "body_mass_kg"} and not other
    form.update(height_m=1.7, body_mass_kg=60.0)
    info, by_field, other = participant_problems(form)
    assert info is not None and info.height_m == 1.7 and not by_field and not other
