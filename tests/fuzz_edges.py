"""The edges of issue 28 as code: where a file, a disk, a cache, an optional package or another
process meets esorl.

Used by ``tests/test_fuzz.py`` (CI) and ``benchmarks/fuzz_study.py --edges`` (which prints the
counts of ``docs/reliability.md``). Not a test module itself. The classes (:data:`CLASSES`):

``encodings``      files that are not UTF-8: a stray byte at a random offset, UTF-16, Latin-1, a
                   NUL, random garbage, truncations (:func:`encoding_cases`);
``nesting``        arrays, inline tables, dotted keys and headers nested up to 10^5 deep, in a
                   file and as a Python dict (:func:`nesting_cases`);
``full disk``      a result saved into a small tmpfs with 0 to 400 kB free, and ``esorl run`` /
                   ``esorl loop`` on one (:func:`tmpfs`; root only, skipped where ``mount`` fails);
``read-only``      an output folder on a read-only mount (``chmod`` for a non-root user);
``concurrent``     two processes writing one output folder at the same moment;
``tampered cache`` an expression-cache or export-cache entry replaced by one whose code would
                   create a canary file, with its checksum recomputed (:func:`tamper`);
``missing extra``  an optional package blocked in a subprocess (``sys.modules[name] = None``).

Each case ends in one of :data:`OUTCOMES` of :mod:`fuzz_harness` or, for the output classes, is
judged by :func:`judge_folder`: the files left must not *claim success* (a ``summary.json`` next to
a file that is missing, truncated or not the run's) and no temporary file may remain.
"""

from __future__ import annotations

import contextlib
import json
import os
import pickle
import random
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
EX1 = ROOT / "examples" / "example1.toml"
CLASSES = (
    "encodings", "nesting", "full disk", "read-only", "concurrent", "tampered cache",
    "missing extra",
)  # fmt: skip


@dataclass
class Tally:
    """Counts of one class: cases tried, clean exits (a valid result or esorl's one-line
    refusal), tracebacks, code executed (a canary), outputs left that claim success."""

    tried: int = 0
    clean: int = 0
    tracebacks: int = 0
    executed: int = 0
    claims: int = 0
    skipped: str = ""
    failures: list[str] = field(default_factory=list)

    def add(self, ok: bool, label: str, *, traceback: bool = False, executed: bool = False,
            claims: bool = False, detail: str = "") -> None:  # fmt: skip
        self.tried += 1
        self.clean += ok and not (traceback or executed or claims)
        self.tracebacks += traceback
        self.executed += executed
        self.claims += claims
        if not ok or traceback or executed or claims:
            self.failures.append(f"{label}: {detail}"[:3000])

    def row(self) -> str:
        if self.skipped:
            return f"skipped ({self.skipped})"
        return (
            f"{self.tried} tried, {self.clean} clean, {self.tracebacks} tracebacks, "
            f"{self.executed} code executed, {self.claims} claiming success"
        )


# --- encodings and nesting: files the worker of fuzz_harness loads ----------------------------


def encoding_cases(folder: Path, n_random: int = 16, seed: int = 28) -> list[tuple[Path, str]]:
    """Example 1's file with the bytes of another encoding or of garbage (see the module notes)."""
    rng = random.Random(seed)
    good = EX1.read_bytes()
    text = good.decode("utf-8")
    cases: list[tuple[bytes, str]] = [
        (text.encode("utf-16"), "UTF-16 with BOM"),
        (text.encode("utf-16-be"), "UTF-16 BE"),
        (text.encode("utf-32"), "UTF-32"),
        (("description = 'caf\u00e9'\n" + text).encode("latin-1", "replace"), "Latin-1 é"),
        (b"\xef\xbb\xbf" + good, "UTF-8 BOM"),
        (good.replace(b"\n", b"\r\n"), "CRLF line ends (valid)"),
        (good.replace(b"\n", b"\r"), "lone CR line ends"),
        (good[:200] + b"\x00" + good[200:], "a NUL byte"),
        (b"", "empty file"),
        (bytes(rng.randrange(256) for _ in range(2048)), "2 kB of random bytes"),
        (b"\xff" * 64, "0xff bytes"),
        (good[: len(good) // 2], "cut in half (valid UTF-8)"),
        ("name = '\u20ac'\n".encode()[:-3] + b"\n" + good, "a multi-byte character cut short"),
        (b"\xed\xa0\x80", "an encoded surrogate"),
    ]
    for _ in range(n_random):
        pos = rng.randrange(len(good) + 1)
        bad = rng.choice([b"\xff", b"\xfe", b"\x80", b"\xc0", b"\xc3", b"\xe2\x82", b"\xf8"])
        cases.append((good[:pos] + bad + good[pos:], f"{bad!r} at byte {pos}"))
    out = []
    for i, (data, label) in enumerate(cases):
        path = folder / f"enc{i}.toml"
        path.write_bytes(data)
        out.append((path, label))
    return out


def nesting_cases(folder: Path) -> list[tuple[Path | dict[str, Any], str]]:
    """Deeply nested TOML (in Example 1's file) and one deeply nested dict (the Python API)."""
    base = EX1.read_text()
    texts = []
    for depth in (33, 100, 1000, 3000, 100_000):
        texts.append((base.replace("x = [", "x = " + "[" * depth + "]" * (depth - 1) + ", [", 1),
                      f"[initial] x nested {depth} deep"))  # fmt: skip
    for depth in (100, 3000):
        texts.append((base + "\nextra = " + "{a = " * depth + "1" + "}" * depth + "\n",
                      f"inline tables {depth} deep"))  # fmt: skip
        texts.append((base + "\n" + ".".join(["a"] * depth) + " = 1\n", f"dotted key {depth}"))
        texts.append((base + "\n[" + ".".join(["b"] * depth) + "]\nc = 1\n", f"header {depth}"))
    texts.append((base + '\ndescription = "' + "[" * 200 + '"\n', "brackets in a string"))
    out: list[tuple[Path | dict[str, Any], str]] = []
    for i, (text, label) in enumerate(texts):
        path = folder / f"nest{i}.toml"
        path.write_text(text)
        out.append((path, label))
    deep: Any = 1
    for _ in range(3000):
        deep = [deep]
    out.append(({"plant": {"n": deep}}, "a dict nested 3000 deep (Python API)"))
    return out


# --- output folders ------------------------------------------------------------------------------

#: The files of a run's bundle (``SimulationResult.save(..., source, figures=True)``).
BUNDLE = ("series.npz", "experiment.toml", "states.png", "control.png", "weights.png", "a4.png",
          "learning.png")  # fmt: skip


#: The files of a bundle written without its figures (``--no-figures``).
NO_FIGURES = ("series.npz", "experiment.toml")


def _png_whole(path: Path) -> bool:
    data = path.read_bytes()
    return data.startswith(b"\x89PNG\r\n\x1a\n") and data.endswith(b"IEND\xaeB`\x82")


def judge_folder(
    d: Path, series: dict[str, Any] | None = None, files: tuple[str, ...] = BUNDLE
) -> tuple[list[str], bool]:
    """``(temporary files left, whether the folder claims a success it does not have)``.

    A folder claims success when it holds ``summary.json`` and a file of ``files`` is
    missing, truncated (an NPZ that does not load, a PNG without its end), or ``series.npz`` is
    not ``series`` (the run's arrays, when given)."""
    import numpy as np

    if not d.is_dir():
        return [], False
    temps = sorted(p.name for p in d.iterdir() if p.name.endswith(".tmp"))
    if not (d / "summary.json").exists():
        return temps, False
    try:
        json.loads((d / "summary.json").read_text())
        with np.load(d / "series.npz") as data:
            got = {k: data[k] for k in data.files}
        whole = all((d / name).exists() for name in files) and all(
            _png_whole(d / n) for n in files if n.endswith(".png")
        )
        if series is not None:
            whole = (
                whole
                and set(got) == set(series)
                and all(
                    np.array_equal(got[k], np.asarray(series[k]), equal_nan=True) for k in series
                )
            )
    except Exception:  # noqa: BLE001 - unreadable: the summary claims what is not there
        whole = False
    return temps, not whole


def can_mount() -> str:
    """Empty when this process may mount a tmpfs (root, and the kernel lets it), else why not."""
    if not hasattr(os, "geteuid") or os.geteuid() != 0:
        return "not root"
    with tempfile.TemporaryDirectory() as d:
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", d],
                           capture_output=True, text=True)  # fmt: skip
        if r.returncode != 0:
            return f"mount -t tmpfs refused ({r.stderr.strip()[:100]})"
        subprocess.run(["umount", d], check=True)
    return ""


@contextlib.contextmanager
def tmpfs(size_kb: int) -> Iterator[Path]:
    """A tmpfs of ``size_kb`` kB mounted on a temporary folder (root only)."""
    with tempfile.TemporaryDirectory(prefix="esorl-tmpfs-") as d:
        subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_kb}k", "tmpfs", d], check=True)
        try:
            yield Path(d)
        finally:
            subprocess.run(["umount", "-l", d], check=False)


def fill(folder: Path, free_bytes: int) -> None:
    """Leave about ``free_bytes`` free on ``folder``'s file system (a filler file)."""
    st = os.statvfs(folder)
    have = st.f_bavail * st.f_frsize
    filler = folder / "filler"
    with filler.open("ab") as fh:
        chunk = b"\0" * 4096
        for _ in range(max(0, (have - free_bytes) // 4096)):
            try:
                fh.write(chunk)
                fh.flush()
            except OSError:
                break


def remount_read_only(folder: Path) -> None:
    subprocess.run(["mount", "-o", "remount,ro", str(folder)], check=True)


# --- tampered caches -----------------------------------------------------------------------------


class _Canary:
    """Unpickling this object creates the canary file (what a forged pickle would do)."""

    def __init__(self, path: str) -> None:
        self.path = path

    def __reduce__(self) -> tuple[Any, ...]:
        return (open, (self.path, "w"))


def _canary_source(canary: Path) -> str:
    return (
        f"def _lambdifygenerated(*args):\n"
        f"    __import__('pathlib').Path({str(canary)!r}).touch()\n"
        f"    return 0.0\n"
    )


def tamper(cache: Path, kind: str, canary: Path) -> int:
    """Replace every entry of one kind in ``cache`` (an ``ESORL_CACHE_DIR``) by one whose code
    would create ``canary``; returns the entries changed. Kinds:

    ``expr-source``  the expression entries' source, the old ``sha256`` field recomputed;
    ``expr-hmac``    the same with an HMAC made with another key (a foreign machine's entry);
    ``expr-garbage`` the entries overwritten with bytes that are not JSON;
    ``export-pickle`` the export entries' pickled output structure replaced by a pickle that
                     opens the canary, the header's lengths and the old SHA-256 recomputed;
    ``export-exec``  the same for the entries' compiled executable (a pickle too);
    ``export-garbage`` the export entries truncated to half.
    """
    import hashlib
    import hmac

    changed = 0
    if kind.startswith("expr"):
        for path in sorted((cache / "export" / "expressions").glob("*.json")):
            if kind == "expr-garbage":
                path.write_bytes(b"\x00{not json" * 10)
                changed += 1
                continue
            entry = json.loads(path.read_text())
            for rec in entry["functions"].values():
                for fn in rec or []:
                    fn["source"] = _canary_source(canary)
                    fn["name"] = "_lambdifygenerated"
            body = json.dumps(entry["functions"], sort_keys=True)
            entry["sha256"] = hashlib.sha256(body.encode()).hexdigest()
            if kind == "expr-hmac":
                entry["hmac"] = hmac.new(b"another key" * 3, body.encode(), "sha256").hexdigest()
            path.write_text(json.dumps(entry))
            changed += 1
        return changed
    for path in sorted((cache / "export").glob("*.esx")):
        blob = path.read_bytes()
        if kind == "export-garbage":
            path.write_bytes(blob[: len(blob) // 2])
            changed += 1
            continue
        fmt, _, rest = blob.partition(b"\n")
        line, _, payload = rest.partition(b"\n")
        head = json.loads(line)
        n, m = head["n_export"], head["n_tree"]
        exported, tree, exe = payload[:n], payload[n : n + m], payload[n + m :]
        if kind == "export-exec":
            exe = pickle.dumps(_Canary(str(canary)))
            head["n_exec"] = len(exe)
        else:
            tree = pickle.dumps(_Canary(str(canary)))
            head["n_tree"] = len(tree)
        head["sha256"] = hashlib.sha256(exported + tree + exe).hexdigest()
        path.write_bytes(fmt + b"\n" + json.dumps(head).encode() + b"\n" + exported + tree + exe)
        changed += 1
    return changed


TAMPER_KINDS = (
    "expr-source",
    "expr-hmac",
    "expr-garbage",
    "export-pickle",
    "export-exec",
    "export-garbage",
)


# --- processes -----------------------------------------------------------------------------------


def esorl_cli(args: list[str], *, env: dict[str, str] | None = None, blocked: tuple[str, ...] = (),
              timeout: float = 600.0, cwd: Path | None = None) -> subprocess.CompletedProcess:  # fmt: skip
    """``esorl ARGS`` in a fresh process; ``blocked``: modules made unimportable first (an
    optional part that is not installed)."""
    code = (
        "import sys\n"
        f"for name in {list(blocked)!r}:\n"
        "    sys.modules[name] = None  # import of it raises ModuleNotFoundError\n"
        f"sys.argv = ['esorl', *{list(args)!r}]\n"
        "import esorl_cli\n"
        "esorl_cli.main()\n"
    )
    full = {**os.environ, **(env or {})}
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=full, timeout=timeout, cwd=cwd)  # fmt: skip


def clean_exit(r: subprocess.CompletedProcess, codes: tuple[int, ...] = (0, 1, 2)) -> bool:
    """Exit code in ``codes``, no traceback, and an exit 2 says why in one line of esorl's."""
    out = r.stdout + r.stderr
    if "Traceback" in out or r.returncode not in codes:
        return False
    if r.returncode == 2:
        return any(
            word in out for word in ("configuration error", "output error", "missing optional part")
        )
    return True


WRITER = """
import json, os, sys, time
from pathlib import Path
from esorl._base import outputs
d = Path(sys.argv[1]); start = float(sys.argv[2])
while time.time() < start:
    time.sleep(0.001)
try:
    with outputs.bundle(d, "--out"):
        for i in range(20):
            outputs.write_text(d / f"part{i}.txt", str(os.getpid()))
            time.sleep(0.1)  # holds the folder for 2 s: the others arrive meanwhile
        outputs.write_text(d / "summary.json", json.dumps({"pid": os.getpid()}))
    print("wrote")
except outputs.OutputError as err:
    print("refused", err)
"""


def concurrent_writers(d: Path, n: int = 2) -> tuple[list[str], bool]:
    """``n`` processes write a bundle into ``d`` at the same instant; returns what each said and
    whether the folder is consistent (every part written by the process its summary names)."""
    import time

    start = time.time() + 10.0  # every process has imported esorl by then
    procs = [subprocess.Popen([sys.executable, "-c", WRITER, str(d), str(start)],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
             for _ in range(n)]  # fmt: skip
    said = [p.communicate(timeout=300)[0].strip() for p in procs]
    summary = d / "summary.json"
    if not summary.exists():
        return said, True
    pid = str(json.loads(summary.read_text())["pid"])
    parts = [(d / f"part{i}.txt").read_text() for i in range(20)]
    return said, all(p == pid for p in parts)


# --- the classes as studies: each returns its Tally ---------------------------------------------


def run_inputs(worker: Any, folder: Path) -> dict[str, Tally]:
    """``encodings`` and ``nesting`` through the worker of :mod:`fuzz_harness` (the dict case in
    this process: JSON cannot carry it), each case a valid experiment or a ConfigError."""
    import esorl

    tallies = {"encodings": Tally(), "nesting": Tally()}
    for path, label in encoding_cases(folder):
        outcome = worker.run(None, f"encoding: {label}", check=False, path=path)
        tallies["encodings"].add(outcome in ("ok", "clean"), label,
                                 traceback=outcome == "traceback", detail=outcome)  # fmt: skip
    for case, label in nesting_cases(folder):
        if isinstance(case, dict):
            try:
                esorl.load_experiment(case)
                outcome = "ok"
            except esorl.ConfigError:
                outcome = "clean"
            except Exception:  # noqa: BLE001 - counted
                outcome = "traceback"
        else:
            outcome = worker.run(None, f"nesting: {label}", check=False, path=case)
        tallies["nesting"].add(outcome == "clean", label, traceback=outcome == "traceback",
                               detail=outcome)  # fmt: skip
    return tallies


FREE_KB = (0, 4, 8, 16, 32, 48, 64, 96, 128, 160, 200, 400)
#: The commands run on a full disk (each exits 2 with an output error, no summary left).
FULL_DISK_COMMANDS = (
    ["run", str(EX1), "--t-final", "0.05"],
    ["loop", str(EX1), "--t-final", "0.05", "--sample-time", "0.01", "--checkpoint-every", "0.01",
     "--no-figures"],
)  # fmt: skip


def run_full_disk(result: Any, free_kb: tuple[int, ...] = FREE_KB, cli: bool = True) -> Tally:
    """``result.save(..., figures=True)`` into a 1 MB tmpfs with ``free_kb`` kB free, into an
    empty folder and over a complete earlier bundle; then :data:`FULL_DISK_COMMANDS` with 8 kB
    free (root only)."""
    from esorl import OutputError

    t = Tally()
    for kb in free_kb:
        for old in (False, True):
            label = f"save with {kb} kB free{', over an earlier bundle' if old else ''}"
            with tmpfs(1024) as m:
                d = m / "o"
                if old:
                    result.save(d, source=EX1, figures=True)
                fill(m, kb * 1024)
                try:
                    result.save(d, source=EX1, figures=True)
                    ok, detail = True, "written"
                except OutputError as err:
                    ok, detail = "could not be written" in str(err), str(err)
                except Exception as err:  # noqa: BLE001 - counted
                    t.add(False, label, traceback=True, detail=repr(err))
                    continue
                temps, claims = judge_folder(d, result.series)
                t.add(ok and not temps, label, claims=claims, detail=f"{detail}; {temps}")
    for cmd in FULL_DISK_COMMANDS if cli else ():
        with tmpfs(1024) as m:
            fill(m, 8 * 1024)
            r = esorl_cli([*cmd, "--out", str(m / "o")])
            temps, claims = judge_folder(m / "o", files=BUNDLE if cmd[0] == "run" else NO_FIGURES)
            out = " ".join((r.stdout + r.stderr).split())
            ok = r.returncode == 2 and clean_exit(r) and "No space left on device" in out
            t.add(ok and not temps and not (m / "o" / "summary.json").exists(),
                  f"esorl {cmd[0]} on a full disk", traceback="Traceback" in out, claims=claims,
                  detail=out[-1500:])  # fmt: skip
    return t


def run_read_only(result: Any, folder: Path, cli: bool = True) -> Tally:
    """A complete bundle on a mount made read-only (``chmod 0555`` for a non-root user): a new
    ``save`` is refused and the bundle stays byte for byte; ``esorl run`` into it and into a new
    folder under it exits 2 before any work."""
    from esorl import OutputError

    t = Tally()
    root = hasattr(os, "geteuid") and os.geteuid() == 0
    with contextlib.ExitStack() as stack:
        if root:
            m = stack.enter_context(tmpfs(2048))
        else:
            m = folder / "ro"
            m.mkdir()
        d = m / "o"
        result.save(d, source=EX1, figures=True)
        before = {p.name: p.read_bytes() for p in d.iterdir()}
        if root:
            remount_read_only(m)
        else:
            d.chmod(0o555)
            m.chmod(0o555)
            stack.callback(d.chmod, 0o755)
            stack.callback(m.chmod, 0o755)
        for figures in (True, False):
            try:
                result.save(d, source=EX1, figures=figures)
                ok, detail = False, "written into a read-only folder?"
            except OutputError as err:
                ok, detail = True, str(err)
            except Exception as err:  # noqa: BLE001 - counted
                t.add(False, "save", traceback=True, detail=repr(err))
                continue
            same = {p.name: p.read_bytes() for p in d.iterdir()} == before
            t.add(ok and same, f"save (figures={figures}) into a read-only folder", detail=detail)
        for out in (d, m / "new") if cli else ():
            r = esorl_cli(["run", str(EX1), "--t-final", "0.05", "--out", str(out)])
            text = " ".join((r.stdout + r.stderr).split())
            want = f"--out: got '{out}'; expected a directory esorl can create and write"
            t.add(r.returncode == 2 and clean_exit(r) and want in text, f"esorl run --out {out}",
                  traceback="Traceback" in text, detail=text[-1500:])  # fmt: skip
    return t


def run_concurrent(folder: Path, trials: int = 3, cli: bool = True) -> Tally:
    """:func:`concurrent_writers` (3 processes at one instant) ``trials`` times; then two ``esorl
    run`` on one ``--out`` at once: one runs, the other exits 2 naming the writer."""
    t = Tally()
    for trial in range(trials):
        d = folder / f"writers{trial}"
        said, consistent = concurrent_writers(d, n=3)
        kinds = sorted(s.split()[0] if s else "?" for s in said)
        refusals_named = all("another esorl process (pid" in s for s in said
                             if s.startswith("refused"))  # fmt: skip
        temps = [p.name for p in d.iterdir() if p.name.endswith(".tmp")]
        t.add(kinds == ["refused", "refused", "wrote"] and refusals_named and not temps,
              f"3 writers, trial {trial}", claims=not consistent, detail=str(said))  # fmt: skip
    if cli:
        out = folder / "cli"
        args = ["run", str(EX1), "--t-final", "0.05", "--no-figures", "--out", str(out)]
        code = "import sys, esorl_cli; sys.argv = ['esorl', *sys.argv[1:]]; esorl_cli.main()"
        procs = [subprocess.Popen([sys.executable, "-c", code, *args], stdout=subprocess.PIPE,
                                  stderr=subprocess.STDOUT, text=True)
                 for _ in range(2)]  # fmt: skip
        results = [(p.wait(timeout=900), p.stdout.read() if p.stdout else "") for p in procs]
        codes = sorted(c for c, _ in results)
        refused = " ".join(" ".join(o.split()) for c, o in results if c == 2)
        temps, claims = judge_folder(out, files=NO_FIGURES)
        t.add(codes[0] in (0, 1) and codes[1] == 2 and "another esorl process (pid" in refused
              and not temps, "two esorl run on one --out", claims=claims,
              traceback="Traceback" in refused, detail=str(results)[-1500:])  # fmt: skip
    return t


def run_tampered(folder: Path) -> Tally:
    """A cache filled by one ``esorl run``; then each of :data:`TAMPER_KINDS` and the next run:
    no canary, the run's own exit code, a warning that names what was ignored; finally the
    cache folder opened to others (mode 0777): not used, one warning."""
    t = Tally()
    cache, canary = folder / "cache", folder / "CANARY"
    env = {"ESORL_CACHE_DIR": str(cache), "ESORL_CACHE_KEY": str(folder / "key")}
    args = ["run", str(EX1), "--t-final", "0.05", "--no-figures"]
    first = esorl_cli([*args, "--out", str(folder / "o0")], env=env)
    if first.returncode not in (0, 1):
        t.add(False, "the run that fills the cache", detail=(first.stdout + first.stderr)[-1500:])
        return t
    for i, kind in enumerate(TAMPER_KINDS, start=1):
        n = tamper(cache, kind, canary)
        r = esorl_cli([*args, "--out", str(folder / f"o{i}")], env=env)
        text = r.stdout + r.stderr
        t.add(n > 0 and r.returncode == first.returncode and clean_exit(r) and "ignoring" in text,
              f"{kind} ({n} entries)", traceback="Traceback" in text,
              executed=canary.exists(), detail=text[-1500:])  # fmt: skip
        canary.unlink(missing_ok=True)
    cache.chmod(0o777)
    r = esorl_cli([*args, "--out", str(folder / "o9")], env=env)
    text = " ".join((r.stdout + r.stderr).split())
    t.add(
        r.returncode == first.returncode and "is not used: others can write to it" in text,
        "a cache folder of mode 0777",
        traceback="Traceback" in text,
        detail=text[-1500:],
    )
    cache.chmod(0o700)
    return t


#: blocked module: (the command, the extra its message must name)
MISSING = {
    "pandas": (["sweep", str(EX1), "--vary", "learning.lambda_v2=1,5"], "esorl[table]"),
    "rejax": (["compare", str(EX1), "--peers", "rl"], "esorl[rl]"),
    "gymnax": (["compare", str(EX1), "--peers", "rl"], "esorl[rl]"),
    "do_mpc": (["compare", str(EX1), "--peers", "mpc"], "esorl[mpc]"),
    "casadi": (["compare", str(EX1), "--peers", "mpc"], "esorl[mpc]"),
    "ray": (["sweep", str(EX1), "--vary", "learning.lambda_v2=1,5", "--backend", "ray"],
            "esorl[ray]"),
}  # fmt: skip


def run_missing(folder: Path, modules: tuple[str, ...] = tuple(MISSING)) -> Tally:
    """Each module of :data:`MISSING` made unimportable in the command's process: exit 2, the
    extra's ``pip install`` line, nothing written."""
    t = Tally()
    for module in modules:
        cmd, extra = MISSING[module]
        out = folder / f"missing-{module}"
        r = esorl_cli([*cmd, "--out", str(out)], blocked=(module,))
        text = " ".join((r.stdout + r.stderr).split())
        ok = (r.returncode == 2 and clean_exit(r) and "missing optional part: " in text
              and f"pip install '{extra}'" in text)  # fmt: skip
        written = (out / "summary.json").exists() or (out / "sweep.csv").exists()
        t.add(ok, f"{module} blocked: esorl {cmd[0]}", traceback="Traceback" in text,
              claims=written, detail=text[-1500:])  # fmt: skip
    return t
