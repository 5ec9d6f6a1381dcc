"""`exoconsole protocols`: output and exit codes, through the real CLI."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from console.cli import main
from protocols import BUILTIN_DIR

NAMES = ["bench-step", "bench-ramp", "bench-sine", "pendulum", "friction-id", "ga-calibration",
         "familiarization", "mjt", "sine-sweep", "suit-study"]


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_list_shows_all_builtins_with_counts(capsys) -> None:
    code, out, _ = run(capsys, "protocols")
    assert code == 0
    lines = {ln.split()[0]: ln.split() for ln in out.splitlines()[1:]}
    assert sorted(lines) == sorted(NAMES)
    assert lines["mjt"][1:3] == ["suit", "12"]
    assert lines["bench-step"][1:3] == ["bench", "120"]
    assert run(capsys, "protocols", "list")[1] == out


def test_show_json_is_the_documented_format(capsys) -> None:
    code, out, _ = run(capsys, "protocols", "show", "suit-study", "--participant", "3", "--json")
    assert code == 0
    d = json.loads(out)
    assert list(d) == ["protocol", "seed", "participant_number", "condition_order", "total_duration_s", "trials"]
    assert d["protocol"] == "suit-study" and d["seed"] == 3 and d["participant_number"] == 3
    assert sorted(d["condition_order"]) == ["DF", "IF", "unpowered"]
    mjt = [t for t in d["trials"] if t["kind"] == "mjt"]
    assert all({"index", "block", "condition", "kind", "start_s", "duration_s", "analysed_from_s",
                "target_deg", "peak_speed_deg_s"} <= set(t) for t in mjt)
    assert all("frequency_hz" in t for t in d["trials"] if t["kind"] == "sine")


def test_show_seed_and_condition(capsys) -> None:
    code, out, _ = run(capsys, "protocols", "show", "mjt", "--seed", "5", "--condition", "IF", "--json")
    d = json.loads(out)
    assert code == 0 and d["seed"] == 5 and d["condition_order"] == ["IF"]
    code, out, _ = run(capsys, "protocols", "show", "mjt", "--seed", "5")
    assert code == 0 and "seed 5" in out and len([ln for ln in out.splitlines() if " mjt " in ln]) == 12


def test_show_unknown_name_exits_2_with_a_suggestion(capsys) -> None:
    code, out, err = run(capsys, "protocols", "show", "mtj")
    assert code == 2 and out == "" and "did you mean 'mjt'?" in err and "Traceback" not in err


def test_show_bad_condition_exits_2(capsys) -> None:
    code, _, err = run(capsys, "protocols", "show", "bench-step", "--condition", "unpowered")
    assert code == 2 and "unknown condition" in err


def test_check_good_files_exit_0(capsys) -> None:
    code, out, _ = run(capsys, "protocols", "check", str(BUILTIN_DIR))
    assert code == 0 and out.count(": ok (") == 10


def test_check_misspelt_key_is_a_two_line_report_exit_2(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text((BUILTIN_DIR / "mjt.toml").read_text().replace("peak_speed_deg_s", "peak_sped_deg_s"))
    good = tmp_path / "good.toml"
    shutil.copy(BUILTIN_DIR / "mjt.toml", good)
    code, out, err = run(capsys, "protocols", "check", str(good), str(bad))
    assert code == 2
    assert f"{good}: ok" in out
    lines = err.strip().splitlines()
    assert len(lines) == 2
    assert lines[0].startswith(f"{bad}: blocks[0].reference.peak_sped_deg_s: unknown key, did you mean 'peak_speed_deg_s'?")
    assert "nothing was run" in lines[1]


def test_protocol_dir_and_environment_add_user_protocols(tmp_path: Path, capsys, monkeypatch) -> None:
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "my-mjt.toml").write_text((BUILTIN_DIR / "mjt.toml").read_text().replace("repetitions = 4", "repetitions = 1"))
    (mine / "broken.toml").write_text("kind = 'suit'\n")
    code, out, _ = run(capsys, "protocols", "--protocol-dir", str(mine))
    assert code == 0
    row = next(ln for ln in out.splitlines() if ln.startswith("my-mjt "))
    assert row.split()[2] == "3" and str(mine / "my-mjt.toml") in row
    assert "INVALID" in next(ln for ln in out.splitlines() if ln.startswith("broken "))
    code, out, _ = run(capsys, "protocols", "show", "my-mjt", "--protocol-dir", str(mine), "--json")
    assert code == 0 and len(json.loads(out)["trials"]) == 3
    code, _, err = run(capsys, "protocols", "show", "my-mjt")
    assert code == 2
    other = tmp_path / "other"
    other.mkdir()
    (other / "mjt.toml").write_text((BUILTIN_DIR / "mjt.toml").read_text().replace("repetitions = 4", "repetitions = 2"))
    monkeypatch.setenv("EXOCONSOLE_PROTOCOLS", f"{mine}{os.pathsep}{other}")
    code, out, _ = run(capsys, "protocols", "show", "mjt", "--json")
    assert code == 0 and len(json.loads(out)["trials"]) == 6  # the user's mjt shadows the built-in
    code, out, _ = run(capsys, "protocols", "show", "my-mjt", "--json")
    assert code == 0


def test_the_installed_command_runs(tmp_path: Path) -> None:
    exe = Path(sys.executable).parent / "exoconsole"
    bad = tmp_path / "x.toml"
    bad.write_text('description = 1\nkind = "moon"\n')
    r = subprocess.run([str(exe), "protocols", "check", str(bad)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert f"{bad}: description: wrong type" in r.stderr and f"{bad}: kind: not a known value" in r.stderr
    assert f"{bad}: end_effector: missing" in r.stderr and f"{bad}: blocks: missing" in r.stderr
    r = subprocess.run([str(exe), "protocols", "show", "mjt", "--seed", "1", "--json"], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0 and json.loads(r.stdout)["seed"] == 1


def test_missing_protocol_dir_is_reported(tmp_path: Path, capsys) -> None:
    code, _, err = run(capsys, "protocols", "--protocol-dir", str(tmp_path / "nope"))
    assert code == 2 and "--protocol-dir: not a directory" in err


def test_a_directory_or_binary_given_as_protocol_is_a_clear_error(tmp_path: Path, capsys) -> None:
    blob = tmp_path / "blob.toml"
    blob.write_bytes(b"\xff\xfe\x00binary")
    for target in (str(tmp_path) + "/", str(blob)):
        code, _, err = run(capsys, "protocols", "show", target)
        assert code == 2 and "Traceback" not in err and err.splitlines()[0].startswith(target.rstrip("/"))
