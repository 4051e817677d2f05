"""Reliability at the edges (issue 28): every failure is one line and exit 2, outputs are
all-or-nothing, caches are data, ``--help`` prints every word, ``check --json`` stays JSON.

The larger classes (full disks on a tmpfs, read-only mounts, concurrent ``esorl`` processes,
tampered caches, blocked imports) run in ``tests/test_fuzz.py``; these are the pieces.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest
from typer.testing import CliRunner

from esorl import ConfigError, MissingExtraError, OutputError
from esorl._base import extras, outputs, signing
from esorl._cli.app import app
from esorl._config.load import MAX_NESTING, read_config

ROOT = Path(__file__).resolve().parents[1]
EX1 = ROOT / "examples" / "example1.toml"
runner = CliRunner()


def _flat(text: str) -> str:
    return " ".join(text.split())


# --- 1. inputs: the file, its bytes and its depth ----------------------------------------------


def test_a_file_that_is_not_utf8_is_refused_naming_the_byte(tmp_path):
    data = EX1.read_bytes()
    bad = tmp_path / "bad.toml"
    bad.write_bytes(data[:321] + b"\xe9" + data[321:])  # a Latin-1 é
    line = data[:321].count(b"\n") + 1
    with pytest.raises(ConfigError) as err:
        read_config(bad)
    assert f"experiment file '{bad}': byte 321 (line {line}) is b'\\xe9', not UTF-8" in str(
        err.value
    )


@pytest.mark.parametrize("depth", [MAX_NESTING + 3, 3000, 200_000])
def test_toml_nested_deeper_than_the_limit_is_refused_before_the_parser(tmp_path, depth):
    deep = tmp_path / "deep.toml"
    deep.write_text("a = " + "[" * depth + "]" * depth + "\n")
    with pytest.raises(ConfigError, match=f"nested more than {MAX_NESTING} deep"):
        read_config(deep)


def test_nesting_the_bracket_scan_cannot_see_is_refused_after_parsing(tmp_path):
    dotted = tmp_path / "dotted.toml"
    dotted.write_text(".".join(["a"] * 3000) + " = 1\n")  # tables by dotted keys: no brackets
    with pytest.raises(ConfigError, match=f"nested 33 deep; expected at most {MAX_NESTING}"):
        read_config(dotted)
    deep: object = 1
    for _ in range(5000):
        deep = [deep]
    with pytest.raises(ConfigError, match="experiment: 'plant.n"):
        read_config({"plant": {"n": deep}})


# --- 2. outputs: all-or-nothing, summary last, one writer per folder ---------------------------


def test_a_write_that_fails_leaves_the_old_file_and_no_temporary(tmp_path):
    path = outputs.write_text(tmp_path / "a.txt", "old")

    class Boom(Exception):
        pass

    with pytest.raises(Boom), outputs.replacing(path) as tmp:
        tmp.write_text("half")
        raise Boom
    assert path.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["a.txt"]
    with pytest.raises(OutputError, match=r"'.*a\.txt' could not be written \(No space"):
        with outputs.replacing(path):
            raise OSError(28, "No space left on device")
    assert path.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["a.txt"]


def test_a_bundle_removes_its_summary_first_and_writes_it_last(tmp_path):
    outputs.write_text(tmp_path / "summary.json", '{"status": "ok"}')  # an earlier run's
    with pytest.raises(OutputError), outputs.bundle(tmp_path) as d:
        assert not (d / "summary.json").exists()  # nothing claims success while writing
        outputs.write_text(d / "series.txt", "new")
        raise OSError(28, "No space left on device")
    assert not (tmp_path / "summary.json").exists()


def test_temporary_files_of_killed_writers_are_removed(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True).stdout.strip()  # fmt: skip
    orphan = tmp_path / f".x.npz.{dead}.abc.tmp"
    orphan.write_bytes(b"half")
    mine = tmp_path / f".x.npz.{os.getpid()}.def.tmp"
    mine.write_bytes(b"mine")
    outputs.write_bytes(tmp_path / "x.npz", b"whole")
    assert not orphan.exists() and mine.exists()


HOLDER = """
import sys, time
from esorl._base import outputs
lock = outputs.lock_folder(sys.argv[1])
print("held", flush=True)
time.sleep(60)
"""


def test_a_second_process_is_refused_a_folder_another_holds(tmp_path):
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(tmp_path)],
                            stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "held"
        with pytest.raises(OutputError) as err:
            outputs.lock_folder(tmp_path, "--out")
        assert _flat(str(err.value)) == (
            f"--out: got '{tmp_path}'; another esorl process (pid {proc.pid}) is writing there; "
            "expected a folder no other esorl is writing: wait until it ends, or choose another "
            "folder"
        )
    finally:
        proc.kill()
        proc.wait()
    for _ in range(100):  # the lock goes with the process
        try:
            with outputs.lock_folder(tmp_path), outputs.lock_folder(tmp_path):  # re-entrant
                break
        except OutputError:
            time.sleep(0.05)
    else:
        pytest.fail("the lock outlived its process")


def test_a_command_gives_its_folder_back_when_it_ends(tmp_path):
    res = runner.invoke(app, ["run", str(tmp_path / "none.toml"), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2
    res = runner.invoke(app, ["sweep", str(EX1), "--vary", "nonsense",
                              "--out", str(tmp_path / "o")])  # fmt: skip
    assert res.exit_code == 2  # a bad --vary, after --out was locked
    code = "import sys; from esorl._base import outputs; outputs.lock_folder(sys.argv[1])"
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path / "o")], capture_output=True)
    assert r.returncode == 0, r.stderr  # another process can take it


# --- 3. caches are data ------------------------------------------------------------------------


@pytest.fixture
def key_file(tmp_path, monkeypatch):
    path = tmp_path / "conf" / "cache-key"
    monkeypatch.setenv(signing.KEY_ENV, str(path))
    signing._load_key.cache_clear()
    monkeypatch.setattr(signing, "_warned", set())
    yield path
    signing._load_key.cache_clear()


def test_the_key_is_made_once_private_and_outside_the_cache(key_file):
    tag = signing.sign(b"entry")
    assert tag is not None and signing.verify(tag, b"entry") and not signing.verify(tag, b"other")
    assert key_file.stat().st_mode & 0o777 == 0o600
    assert key_file.parent.stat().st_mode & 0o777 == 0o700
    first = key_file.read_bytes()
    signing._load_key.cache_clear()
    assert signing.sign(b"entry") == tag and key_file.read_bytes() == first
    assert signing.sign(b"a", b"bc") != signing.sign(b"ab", b"c")  # the parts are delimited


def test_a_key_others_can_read_is_not_used(key_file):
    signing.key()
    key_file.chmod(0o644)
    signing._load_key.cache_clear()
    with pytest.warns(UserWarning, match=r"not used \(others can read or write it \(mode 0644"):
        assert signing.key() is None
    assert signing.sign(b"entry") is None and not signing.verify("00", b"entry")


def test_a_folder_others_can_write_is_refused(tmp_path):
    d = tmp_path / "c"
    d.mkdir(mode=0o700)
    assert signing.folder_problem(d) is None
    d.chmod(0o777)
    assert "others can write to it (mode 0777" in signing.folder_problem(d)
    d.chmod(0o700)
    open_parent = tmp_path / "open"
    (open_parent / "c").mkdir(parents=True, mode=0o700)
    open_parent.chmod(0o777)
    assert f"the folder above it, {open_parent} (mode 0777, no sticky bit)" in (
        signing.folder_problem(open_parent / "c") or ""
    )
    open_parent.chmod(0o1777)  # sticky, like /tmp: others cannot replace what is not theirs
    assert signing.folder_problem(open_parent / "c") is None


def test_a_cache_folder_others_can_write_is_not_used_with_one_warning(tmp_path, monkeypatch):
    from esorl._base import export_cache, runtime

    d = tmp_path / "cache"
    d.mkdir()
    d.chmod(0o777)
    monkeypatch.setattr(signing, "_warned", set())
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert runtime.enable_compile_cache(d) is None
        assert runtime.enable_compile_cache(d) is None
    texts = [str(w.message) for w in caught if "is not used" in str(w.message)]
    assert len(texts) == 1 and f"the compile cache folder {d} is not used: others can" in texts[0]
    assert export_cache.directory() is None


def test_a_tampered_expression_entry_is_never_compiled(tmp_path, key_file, monkeypatch):
    """The issue's attack: an entry's source replaced by code that creates a canary file, its
    checksum recomputed. The next build ignores it (one warning), parses the file and rewrites
    the entry; nothing runs."""
    sys.path.insert(0, str(ROOT / "tests"))
    import fuzz_edges as fe

    from esorl._base import export_cache as ec
    from esorl._config.experiment import build

    monkeypatch.delenv("ESORL_EXPORT_CACHE", raising=False)
    cache, canary = tmp_path / "cache", tmp_path / "CANARY"
    ec.set_directory(cache / "export")
    try:
        cfg, path = read_config(EX1)
        build(cfg, path)  # writes the entry
        assert fe.tamper(cache, "expr-source", canary) == 1
        monkeypatch.setattr(signing, "_warned", set())
        with pytest.warns(UserWarning, match="its HMAC does not verify"):
            exp = build(read_config(EX1)[0], path)
        assert not canary.exists()
        import jax.numpy as jnp

        x = jnp.asarray([0.3, -1.1])
        assert float(exp.controller.learner.basis.phi(x)[0]) == pytest.approx(0.09)  # x1²
        entry = json.loads(next((cache / "export" / "expressions").glob("*.json")).read_text())
        assert "__import__" not in json.dumps(entry)  # rewritten from the parse
    finally:
        ec.set_directory(None)


# --- extras, help, check --json, EQX_ON_ERROR -----------------------------------------------------


def test_a_missing_extra_names_its_pip_line(monkeypatch):
    monkeypatch.setitem(sys.modules, "pandas", None)
    with pytest.raises(MissingExtraError) as err:
        extras.require("table", "esorl sweep")
    assert str(err.value) == (
        "esorl sweep needs the optional part 'table' (pandas: not installed); install it with: "
        "pip install 'esorl[table]'"
    )
    assert isinstance(err.value, ImportError) and isinstance(err.value, ConfigError)
    assert set(extras.EXTRAS) <= set(_extras_of_pyproject())


def _extras_of_pyproject() -> list[str]:
    import tomllib

    return list(
        tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    )


@pytest.mark.parametrize(
    ("command", "words"),
    [
        (["sweep"], ["may hold a [sweep] table", "overrides the [sweep] table's key"]),
        (["compare"], ["(do-mpc NMPC, esorl[mpc])", "trained on the plant, esorl[rl])"]),
        (["run"], ["Override [simulation] t_final (s).", "overrides [loop] sample_time",
                   "in the [loop] table of the file"]),
        (["loop"], ["overrides [loop] sample_time.", "Override [simulation] t_final (s)."]),
    ],
)  # fmt: skip
def test_help_prints_every_word(command, words):
    res = runner.invoke(app, [*command, "--help"], env={"COLUMNS": "400", "TERMINAL_WIDTH": "400"})
    assert res.exit_code == 0
    text = _flat(res.output)
    for w in words:
        assert w in text, (w, text)


@pytest.mark.parametrize("command", [[], ["check"], ["run"], ["sweep"], ["compare"], ["zoo"]])
def test_flags_show_as_flags(command):
    res = runner.invoke(app, [*command, "--help"], env={"COLUMNS": "400", "TERMINAL_WIDTH": "400"})
    assert res.exit_code == 0 and "<bool>" not in res.output, res.output
    assert "--help" in res.output


def test_check_json_is_json_for_every_outcome(tmp_path, monkeypatch):
    bad = tmp_path / "bad.toml"
    bad.write_text(EX1.read_text().replace("eps = 0.02", "eps = 1.5"))
    res = runner.invoke(app, ["check", "--json", str(bad)])
    doc = json.loads(res.stdout)
    assert res.exit_code == 2 and doc["exit_code"] == 2 and doc["file"] == str(bad)
    assert doc["outcome"] == "configuration error"
    assert "[observer] eps: got 1.5; expected a number in (0, 1)" in doc["message"]
    assert doc["message"] in _flat(res.stderr)
    import esorl._experiments.checks as checks

    def broken(exp):
        raise RuntimeError("boom")

    monkeypatch.setattr(checks, "check_experiment", broken)
    monkeypatch.setenv("ESORL_LOG_DIR", str(tmp_path / "logs"))
    res = runner.invoke(app, ["check", "--json", str(EX1)])
    doc = json.loads(res.stdout)
    assert res.exit_code == 3 and doc["outcome"] == "internal error" and Path(doc["log"]).exists()
    assert "RuntimeError: boom; this is a bug in esorl" in doc["message"]


def test_enable_compile_cache_after_import_does_not_warn_when_eqx_on_error_is_unset(tmp_path):
    code = (
        "import warnings, esorl\n"
        "with warnings.catch_warnings(record=True) as w:\n"
        "    warnings.simplefilter('always')\n"
        f"    esorl.enable_compile_cache({str(tmp_path / 'c')!r})\n"
        "print([str(x.message) for x in w])\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "EQX_ON_ERROR"}
    env[signing.KEY_ENV] = str(tmp_path / "key")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert r.returncode == 0 and r.stdout.strip() == "[]", r.stdout + r.stderr


def test_zoo_refuses_a_plant_file_that_is_not_utf8_before_any_run(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_bytes(EX1.read_bytes() + b"\n# \xff\n")
    res = runner.invoke(app, ["zoo", str(bad), "--out", str(tmp_path / "z")])
    assert res.exit_code == 2, res.output
    assert f"experiment file '{bad}': byte {len(EX1.read_bytes()) + 3}" in _flat(res.output)
    assert not (tmp_path / "z" / "zoo.json").exists()
