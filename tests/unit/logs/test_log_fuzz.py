"""Damaged and foreign MCAP files given to `hydrod log info`, `hydrod report` and
`hydrod replay`: each ends with its documented exit status (log info and report 0 or 1,
replay 0, 1 or 2) and a message, never a traceback, in bounded time and memory.

The files: a real hydrod log (a daemon run, so that replay reads it in full) cut at random
offsets, with random bytes flipped, with random ranges overwritten, with record lengths and
chunk sizes made huge; and well-formed MCAP files that are not hydrod logs (foreign topics,
string and nested sample values, a schema that is not JSON, a sample that is not an
object)."""

from __future__ import annotations

import json
import random
import struct
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from mcap.writer import CompressionType, Writer

from hydrod.config import parse_config
from hydrod.daemon import run_daemon

REPO = Path(__file__).resolve().parents[3]
PAPER_CONFIG = REPO / "configs" / "sim-table1-15kg.yaml"
T0_NS = 1_765_000_000_000_000_000
#: per file and command, on this 2-core VM (a file takes ~0.05-2 s); generous for CI load
MAX_SECONDS_PER_RUN = 20.0
MAX_RSS_MB = 1500  # the child's peak, numpy and matplotlib included (~250 MB)


def _source_log(directory: Path) -> Path:
    """A real daemon log (so that replay reads it in full): the paper's Table 1 config on a
    lockstep virtual board, 3 s of plant time with one missed sample, short chunks."""
    data = yaml.safe_load(PAPER_CONFIG.read_text(encoding="utf-8"))
    data["link"]["board"] = {
        **data["link"]["board"],
        "timing": "lockstep",
        "faults": [{"after_syncs": 8, "fault": {"kind": "drop_replies", "count": 1}}],
    }
    data.update(time_scale=5.0, duration_s=3.0)
    data["logging"] = {
        **data.get("logging", {}),
        "directory": str(directory),
        "status_line": False,
        "flush_interval_s": 0.05,
    }
    outcome = run_daemon(
        parse_config(data, "fuzz source"), source="fuzz source", configure_logs=False
    )
    assert outcome.exit_code == 0 and len(outcome.log_paths) == 1
    return outcome.log_paths[0]


def _foreign(
    path: Path, topic: str, schema: bytes, messages: list[bytes], schema_name: str = "hydrod.Sample"
) -> Path:
    with open(path, "xb") as f:
        w = Writer(f, chunk_size=4096, compression=CompressionType.ZSTD)
        w.start(profile="", library="someone-else")
        sid = w.register_schema(name=schema_name, encoding="jsonschema", data=schema)
        cid = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        for i, data in enumerate(messages):
            w.add_message(
                channel_id=cid, log_time=T0_NS + i, data=data, publish_time=T0_NS + i, sequence=i
            )
        w.finish()  # type: ignore[no-untyped-call]
    return path


def _damaged(src: Path, out: Path, rng: random.Random) -> list[Path]:
    data = src.read_bytes()
    files: list[Path] = []

    def put(name: str, blob: bytes) -> None:
        p = out / f"{name}.mcap"
        p.write_bytes(blob)
        files.append(p)

    put("cut_none", data)
    for i in range(12):
        put(f"cut{i}", data[: rng.randrange(8, len(data))])
    for i in range(16):
        b = bytearray(data)
        for _ in range(rng.randrange(1, 24)):
            b[rng.randrange(8, len(b))] = rng.randrange(256)
        put(f"flip{i}", bytes(b))
    for i in range(8):
        b = bytearray(data)
        at = rng.randrange(8, len(b) - 64)
        b[at : at + rng.randrange(8, 64)] = rng.randbytes(64)[: len(b[at : at + 64])]
        put(f"range{i}", bytes(b[: len(data)]))
    # Record lengths and sizes a damaged file may claim: 2**62 bytes, 4 GiB, the file + 1.
    for i, huge in enumerate((2**62, 2**32, len(data) + 1)):
        b = bytearray(data)
        b[9 + 1 : 9 + 9] = struct.pack("<Q", huge)  # the header record's length
        put(f"hugelen{i}", bytes(b))
        b = bytearray(data)
        chunk = data.find(b"zstd")  # a chunk's compression string; its sizes come after
        if chunk > 0:
            b[chunk - 4 - 16 - 8 : chunk - 4 - 16] = struct.pack("<Q", huge)  # uncompressed size
            put(f"hugechunk{i}", bytes(b))
    put("magic_only", data[:8])
    put("empty", b"")
    put("text", b"not an mcap file at all\n" * 10)
    return files


def _foreign_files(out: Path) -> list[Path]:
    number = json.dumps({"type": "object", "properties": {"a": {"type": "number"}}}).encode()
    return [
        _foreign(
            out / "foreign_topics.mcap",
            "/camera/image",
            number,
            [b'{"a": 1}'] * 5,
            schema_name="sensor_msgs.Image",
        ),
        _foreign(
            out / "string_values.mcap",
            "/hydrod/sample",
            number,
            [b'{"cycle": 1, "y_mm": "twelve"}', b'{"cycle": 2, "y_mm": 3.0}'],
        ),
        _foreign(
            out / "nested_values.mcap",
            "/hydrod/sample",
            number,
            [b'{"cycle": 1, "y_mm": {"v": 1}}'],
        ),
        _foreign(out / "list_sample.mcap", "/hydrod/sample", number, [b"[1, 2, 3]"]),
        _foreign(out / "not_json.mcap", "/hydrod/sample", b"{not json", [b"{oops"]),
        _foreign(
            out / "huge_ints.mcap",
            "/hydrod/sample",
            number,
            [
                b'{"cycle": 1e400, "e_mm": 123456789012345678901234567890}',
                b'{"cycle": -1, "e_mm": 1e308, "r_mm": -1e308, "lateness_us": 1e308}',
            ],
        ),
    ]


_CHILD = r"""
import contextlib, io, json, resource, sys, time
from hydrod.cli import main
results = []
for path in sys.argv[2:]:
    for index, cmd in enumerate(json.loads(sys.argv[1])):
        argv = [a.replace("{}", path) for a in cmd]
        out, err = io.StringIO(), io.StringIO()
        t0 = time.monotonic()
        try:
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                rc = main(argv)
            crash = None
        except BaseException as exc:  # what the test forbids
            rc, crash = None, f"{type(exc).__name__}: {exc}"
        results.append({"cmd": index, "file": path, "argv": argv, "rc": rc, "crash": crash,
                        "s": time.monotonic() - t0, "err": err.getvalue()[-400:]})
rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps({"results": results, "rss_mb": rss_mb}))
"""

COMMANDS = {
    "log info": (["log", "info", "{}", "--json"], {0, 1}),
    "report": (["report", "{}", "--json", "--no-figures"], {0, 1}),
    "replay": (["replay", "{}", "--json"], {0, 1, 2}),
}


def _run_child(commands: list[list[str]], files: list[Path]) -> dict[str, object]:
    proc = subprocess.run(
        [sys.executable, "-c", _CHILD, json.dumps(commands), *map(str, files)],
        capture_output=True,
        text=True,
        timeout=1200,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    out: dict[str, object] = json.loads(proc.stdout.splitlines()[-1])
    return out


@pytest.mark.slow
def test_damaged_and_foreign_logs_get_an_exit_status_and_a_message_never_a_traceback(
    tmp_path: Path,
) -> None:
    src = _source_log(tmp_path / "src")
    files = _damaged(src, tmp_path, random.Random(20261219)) + _foreign_files(tmp_path)
    commands = [cmd for cmd, _ in COMMANDS.values()]
    allowed = [codes for _, codes in COMMANDS.values()]
    res = _run_child(commands, files)
    bad = []
    for r in res["results"]:  # type: ignore[attr-defined]
        if r["crash"] is not None or r["rc"] not in allowed[r["cmd"]]:
            bad.append((r["argv"], r["rc"], r["crash"], r["err"]))
        elif r["rc"] != 0 and not r["err"].strip():
            bad.append((r["argv"], r["rc"], "no message on stderr", ""))
        assert r["s"] < MAX_SECONDS_PER_RUN, r
    assert not bad, bad[:5]
    assert float(res["rss_mb"]) < MAX_RSS_MB, res["rss_mb"]  # type: ignore[arg-type]
    # The intact log replays (exit 0): replay read it, so damage to it was really tried.
    intact = [
        r
        for r in res["results"]
        if r["cmd"] == 2  # type: ignore[attr-defined]
        and Path(r["file"]).name == "cut_none.mcap"
    ]
    assert intact and intact[0]["rc"] == 0, intact
    # The foreign files are refused, by name, with what is wrong.
    errs = {
        Path(r["file"]).name: r["err"]
        for r in res["results"]  # type: ignore[attr-defined]
        if r["cmd"] == 0
    }
    assert "not a hydrod run log" in errs["foreign_topics.mcap"]
    assert "'y_mm' is str 'twelve', not a number" in errs["string_values.mcap"]
    assert "not an MCAP file" in errs["text.mcap"]


@pytest.mark.slow
def test_report_with_figures_on_damaged_logs_exits_0_or_1(tmp_path: Path) -> None:
    """The figures too (matplotlib on what is left of a damaged log): a few files, slow."""
    src = _source_log(tmp_path / "src")
    files = _damaged(src, tmp_path, random.Random(7))[::6] + _foreign_files(tmp_path)[-1:]
    res = _run_child([["report", "{}", "--out", str(tmp_path / "figs")]], files)
    for r in res["results"]:  # type: ignore[attr-defined]
        assert r["crash"] is None and r["rc"] in (0, 1), r
        assert r["s"] < MAX_SECONDS_PER_RUN * 3, r
