"""hydrod's logs as Foxglove and Lichtblick read them, and as mcap for Python reads them.

A representative set is written (daemon runs: rotated with a missed sample, one that faults;
a kill -9-style truncated file recovered; a log in the form hydrod wrote before, recovered).
On it: mcap's make_reader reads every message (also at the oldest mcap pyproject allows, when
.ci/run provides it: HYDROD_MCAP_FLOOR_PATH), every channel's schema passes the apps' parser
rules and every message validates against its schema (jsonschema, 2020-12), and the checker a
user runs on their own log (tests/js/check-mcap.mjs: @mcap/core's McapIndexedReader, the same
rules, ajv) passes; it refuses the old form. With HYDROD_CHECKED_LOGS set (.ci/run), the set
is written there, for CI to check again in its own step.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml
from jsonschema import Draft202012Validator
from mcap.reader import make_reader
from mcap.writer import CompressionType, IndexType, Writer

from hydrod.config import parse_config
from hydrod.daemon import run_daemon
from hydrod.logs import LOG_TOPIC, SAMPLE_TOPIC, foxglove_schema_problems, read_run, recover

REPO = Path(__file__).resolve().parents[3]
JS = REPO / "tests" / "js"
PAPER_CONFIG = REPO / "configs" / "sim-table1-15kg.yaml"
T0_NS = 1_765_000_000_000_000_000

needs_node = pytest.mark.skipif(
    shutil.which("node") is None or not (JS / "node_modules" / "@mcap" / "core").is_dir(),
    reason="needs node and `npm ci` in tests/js (.ci/run does both)",
)


def _daemon_log(directory: Path, **changes: Any) -> list[Path]:
    data = yaml.safe_load(PAPER_CONFIG.read_text(encoding="utf-8"))
    faults = changes.pop("faults", [])
    data["link"]["board"] = {**data["link"]["board"], "timing": "lockstep", "faults": faults}
    data.update(time_scale=2.0, duration_s=4.0)  # 2 s of wall time: timing records too
    data["logging"] = {
        **data.get("logging", {}),
        "directory": str(directory),
        "status_line": False,
        "flush_interval_s": 0.05,
        **changes.pop("logging", {}),
    }
    data.update(changes)
    outcome = run_daemon(
        parse_config(data, "readers spec"), source="readers spec", configure_logs=False
    )
    assert outcome.log_paths
    return outcome.log_paths


def legacy_log(path: Path, *, message_indexes: bool = False) -> Path:
    """A log in the form hydrod wrote before this one: nullable sample fields (null for a
    missing value), an event schema of nullable unions, a timing schema without properties,
    no foxglove.Log channel, and (by default) chunk indexes without message indexes."""
    fields = ["cycle", "y_mm", "e_mm", "missed"]
    sample_schema = {
        "title": "hydrod.Sample",
        "type": "object",
        "properties": {f: {"type": ["number", "null"]} for f in fields},
        "required": fields,
        "additionalProperties": False,
    }
    event_schema = {
        "title": "hydrod.Event",
        "type": "object",
        "properties": {
            "kind": {"type": "string"},
            "code": {"type": ["string", "integer", "null"]},
            "cycle": {"type": ["integer", "null"]},
        },
        "required": ["kind"],
    }
    timing_schema = {
        "title": "hydrod.Timing",
        "type": "object",
        "additionalProperties": {"type": ["number", "null"]},
    }
    index = IndexType.ALL if message_indexes else IndexType.ALL & ~IndexType.MESSAGE
    with open(path, "xb") as f:
        w = Writer(f, chunk_size=512, compression=CompressionType.ZSTD, index_types=index)
        w.start(profile="", library="hydrod/0.1.0")
        ids = {}
        for topic, name, schema in (
            ("/hydrod/sample", "hydrod.Sample", sample_schema),
            ("/hydrod/event", "hydrod.Event", event_schema),
            ("/hydrod/timing", "hydrod.Timing", timing_schema),
        ):
            sid = w.register_schema(
                name=name, encoding="jsonschema", data=json.dumps(schema).encode()
            )
            ids[topic] = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        w.add_metadata("config", {"json": json.dumps({"period_s": 0.1})})
        for k in range(30):
            missed = k == 12
            sample = {
                "cycle": k,
                "y_mm": None if missed else 0.5 * k,
                "e_mm": None if missed else math.sin(k),
                "missed": int(missed),
            }
            w.add_message(
                channel_id=ids["/hydrod/sample"],
                log_time=T0_NS + k * 10**8,
                data=json.dumps(sample).encode(),
                publish_time=T0_NS + k * 10**8,
                sequence=k,
            )
        w.add_message(
            channel_id=ids["/hydrod/event"],
            log_time=T0_NS + 13 * 10**8,
            data=json.dumps(
                {
                    "kind": "fault",
                    "code": 2,
                    "reason": "MISSED_SAMPLES",
                    "cycle": 13,
                    "detail": None,
                }
            ).encode(),
            publish_time=T0_NS + 13 * 10**8,
            sequence=0,
        )
        w.add_message(
            channel_id=ids["/hydrod/timing"],
            log_time=T0_NS + 10**9,
            data=b'{"lateness_p99_us": 3.5, "compute_p99_us": null}',
            publish_time=T0_NS + 10**9,
            sequence=0,
        )
        w.finish()  # type: ignore[no-untyped-call]
    return path


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    given = os.environ.get("HYDROD_CHECKED_LOGS")
    out = Path(given) if given else tmp_path_factory.mktemp("checked")
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    rotated = _daemon_log(
        out / "rotated",
        logging={"rotate_bytes": 16384},
        faults=[{"after_syncs": 8, "fault": {"kind": "drop_replies", "count": 1}}],
    )
    assert len(rotated) >= 2
    _daemon_log(
        out / "fault", faults=[{"after_syncs": 10, "fault": {"kind": "drop_replies", "count": 4}}]
    )
    scratch = tmp_path_factory.mktemp("scratch")
    cut = scratch / "crashed.mcap"
    data = rotated[0].read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])
    (out / "recovered").mkdir()
    recover(cut, out / "recovered" / "crashed.recovered.mcap")
    recover(legacy_log(scratch / "legacy.mcap"), out / "recovered" / "legacy.recovered.mcap")
    return out


def _files(logs: Path) -> list[Path]:
    files = sorted(logs.rglob("*.mcap"))
    assert len(files) >= 5
    return files


def test_make_reader_reads_every_message_of_every_file(logs: Path) -> None:
    for path in _files(logs):
        with open(path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            assert summary is not None and summary.statistics is not None, path
            counts: dict[int, int] = {}
            for _, channel, _ in reader.iter_messages():
                counts[channel.id] = counts.get(channel.id, 0) + 1
        assert sum(counts.values()) == summary.statistics.message_count > 0, path
        assert counts == dict(summary.statistics.channel_message_counts), path


_FLOOR_CHILD = r"""
import json, sys
from importlib.metadata import version
from mcap.reader import make_reader
out = {"mcap": version("mcap"), "files": {}}
for path in sys.argv[1:]:
    with open(path, "rb") as f:
        reader = make_reader(f)
        stats = reader.get_summary().statistics
        out["files"][path] = [sum(1 for _ in reader.iter_messages()), stats.message_count]
print(json.dumps(out))
"""


def test_the_oldest_mcap_pyproject_allows_reads_every_message(logs: Path) -> None:
    """HYDROD_MCAP_FLOOR_PATH: a directory with mcap at pyproject's floor installed into it
    (.ci/run: pip install --target); its make_reader must read every message."""
    floor_path = os.environ.get("HYDROD_MCAP_FLOOR_PATH")
    if not floor_path:
        pytest.skip("HYDROD_MCAP_FLOOR_PATH not set (.ci/run installs mcap at its floor)")
    pyproject = (REPO / "pyproject.toml").read_text(encoding="utf-8")
    floor = re.search(r'"mcap>=([0-9.]+)"', pyproject)
    assert floor is not None
    env = {**os.environ, "PYTHONPATH": floor_path}
    proc = subprocess.run(
        [sys.executable, "-c", _FLOOR_CHILD, *map(str, _files(logs))],
        capture_output=True,
        text=True,
        env=env,
        cwd=floor_path,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    res = json.loads(proc.stdout)
    assert res["mcap"] == floor.group(1)
    for path, (read, counted) in res["files"].items():
        assert read == counted > 0, path


def test_every_schema_parses_and_every_message_validates(logs: Path) -> None:
    """The apps' parser rules (hydrod.logs.foxglove_schema_problems) and JSON Schema 2020-12;
    no message holds a null (a missing value is an absent field)."""
    topics: set[str] = set()
    for path in _files(logs):
        with open(path, "rb") as f:
            reader = make_reader(f)
            validators = {}
            for _, channel, message in reader.iter_messages():
                v = validators.get(channel.id)
                if v is None:
                    schema = json.loads(
                        reader.get_summary()
                        .schemas[  # type: ignore[union-attr]
                            channel.schema_id
                        ]
                        .data
                    )
                    assert foxglove_schema_problems(schema) == [], (path, channel.topic)
                    Draft202012Validator.check_schema(schema)
                    v = validators[channel.id] = Draft202012Validator(schema)
                obj = json.loads(message.data)
                errors = [e.message for e in v.iter_errors(obj)]
                assert not errors, (path, channel.topic, obj, errors[:3])
                if channel.topic != LOG_TOPIC:
                    assert None not in obj.values(), (path, channel.topic, obj)
                topics.add(channel.topic)
    assert {SAMPLE_TOPIC, LOG_TOPIC, "/hydrod/event", "/hydrod/timing"} <= topics
    assert read_run(sorted((logs / "rotated").glob("*.mcap"))).timing  # the daemon's own


def test_an_old_log_is_read_and_recover_rewrites_it_in_the_current_form(tmp_path: Path) -> None:
    old = legacy_log(tmp_path / "old.mcap")
    before = read_run(old)
    assert math.isnan(before.samples["y_mm"][12]) and before.events[0]["detail"] is None
    res = recover(old, tmp_path / "new.mcap")
    assert res.upgraded and not res.truncated and res.per_topic[LOG_TOPIC] == 1
    after = read_run(tmp_path / "new.mcap")
    for name in before.sample_fields:
        assert after.samples[name].tolist() == pytest.approx(
            before.samples[name].tolist(), nan_ok=True
        ), name
    assert after.logs[0]["level"] == 4 and "MISSED_SAMPLES (code 2)" in after.logs[0]["message"]


def _check(*args: str) -> tuple[int, dict[str, Any]]:
    proc = subprocess.run(
        ["node", str(JS / "check-mcap.mjs"), *args, "--json"],
        capture_output=True,
        text=True,
        cwd=JS,
        timeout=300,
    )
    assert proc.returncode in (0, 1), proc.stderr
    return proc.returncode, json.loads(proc.stdout)


@needs_node
def test_the_js_checker_passes_on_hydrod_logs(logs: Path) -> None:
    """@mcap/core's McapIndexedReader reads every message the statistics count, the schemas
    pass the rules (foxglove.Log equals @foxglove/schemas' one), ajv validates every message."""
    rc, res = _check(str(logs))
    assert rc == 0, [(f["file"], f["problems"][:3]) for f in res["files"] if f["problems"]]
    assert len(res["files"]) == len(_files(logs))
    for f in res["files"]:
        assert f["reader"] == "McapIndexedReader" and f["messages"] > 0
        assert f["channels"][LOG_TOPIC]["schema"] == "foxglove.Log", f


@needs_node
def test_the_js_checker_refuses_what_the_apps_refuse(tmp_path: Path) -> None:
    """The old form: chunk indexes without message indexes (the indexed reader throws), and,
    with message indexes, nullable field types (the apps drop the channel)."""
    rc, res = _check(str(legacy_log(tmp_path / "no-index.mcap")))
    assert rc == 1
    assert "chunk index without message indexes" in " ".join(res["files"][0]["problems"])
    rc, res = _check(str(legacy_log(tmp_path / "nullable.mcap", message_indexes=True)))
    problems = " ".join(res["files"][0]["problems"])
    assert rc == 1 and 'unsupported type ["number","null"]' in problems, problems
    assert "/hydrod/timing: schema hydrod.Timing" not in problems  # no properties: parses
