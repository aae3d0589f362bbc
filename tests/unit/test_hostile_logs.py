"""Issue 13, finding 9 (log side): ``marscoax log summary|plot|replay|recover`` on damaged or hostile
MCAP files refuse with one line and exit code 1, in bounded memory; ``recover`` reports exactly
what it kept and dropped. Files are real MCAP written by ``FlightLogWriter``, then damaged.

Every test here fails on the code before issue 13 (main at 33e52cc): tracebacks (EndOfFile,
InvalidMagic, ZstdError, KeyError...), ``-8 bytes dropped`` for an empty file, ``(intact)``
after dropping messages, a 65 KB zstd bomb taking ``recover`` past 2 GB RSS.
"""

from __future__ import annotations

import functools
import io
import json
import os
import random
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from gcs_tools.cli import main as cli_main
from gcs_tools.flightlog.flight_log import recover
from gcs_tools.flightlog.log_check import MAGIC, LogFileError
from tests.unit.test_flight_log import FakeClock, _write_flight

REPO = Path(__file__).resolve().parents[2]


@functools.cache
def good_log(n: int = 300) -> bytes:
    buf = io.BytesIO()
    _write_flight(buf, n=n, clock=FakeClock()).close()
    return buf.getvalue()


def _rec(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


def _s(b: bytes) -> bytes:
    return struct.pack("<I", len(b)) + b


def zstd_bomb(n_bytes: int = 2**31, declared: int | None = None, content_size: bool = True) -> bytes:
    """A complete MCAP file (header, one chunk, data end, footer) whose single zstd chunk
    inflates to ``n_bytes`` zeros (2 GiB: a 65 KB file); ``declared`` is what the chunk claims."""
    import zstandard

    c = zstandard.ZstdCompressor(level=3, write_content_size=content_size)
    o = c.compressobj(size=n_bytes if content_size else -1)
    zero = b"\0" * 2**24
    z = b"".join([o.compress(zero) for _ in range(n_bytes // 2**24)] + [o.flush()])
    dec = n_bytes if declared is None else declared
    chunk = struct.pack("<QQQI", 0, 0, dec, 0) + _s(b"zstd") + struct.pack("<Q", len(z)) + z
    return (MAGIC + _rec(0x01, _s(b"") + _s(b"x")) + _rec(0x06, chunk) + _rec(0x0F, struct.pack("<I", 0))
            + _rec(0x02, struct.pack("<QQI", 0, 0, 0)) + MAGIC)


def _records(data: bytes) -> list[tuple[int, int, int]]:
    """(offset, opcode, length) of the top-level records of an intact file."""
    out, off = [], 8
    while off + 9 <= len(data) - 8:
        op, length = struct.unpack_from("<BQ", data, off)
        out.append((off, op, length))
        off += 9 + length
    return out


@functools.cache
def damaged_files(good: bytes) -> dict[str, bytes]:
    recs = _records(good)
    chunk_off, _, chunk_len = next(r for r in recs if r[1] == 0x06)
    flipped = bytearray(good)
    flipped[chunk_off + 9 + chunk_len - 5] ^= 0x40  # inside the first chunk's compressed data
    odd = bytearray(good)
    struct.pack_into("<Q", odd, chunk_off + 1, 2**62)  # a chunk claiming 4 EiB
    return {
        "empty": b"",
        "magic only": MAGIC,
        "garbage": bytes(random.Random(1).randrange(256) for _ in range(5000)),
        "truncated": good[: len(good) // 2],
        "no trailing magic": good[:-8],
        "bit-flipped chunk": bytes(flipped),
        "huge record length": bytes(odd),
        "zstd bomb (declared)": zstd_bomb(2**28),
        "zstd bomb (frame lies)": zstd_bomb(2**28, declared=1000),
        "zstd bomb (no frame size)": zstd_bomb(2**28, declared=1000, content_size=False),
    }


def run_cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    rc = cli_main(argv)
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.mark.parametrize("action", ["summary", "plot", "replay", "recover"])
def test_damaged_files_are_refused_with_one_line_and_rc_1(tmp_path, capsys, action) -> None:
    """Old code: tracebacks (EndOfFile, InvalidMagic, ZstdError, ...) or rc 0 on garbage."""
    for name, data in damaged_files(good_log()).items():
        if action == "recover" and name in ("truncated", "no trailing magic", "bit-flipped chunk",
                                           "huge record length"):
            continue  # recoverable: see the tests below
        path = tmp_path / "bad.mcap"
        path.write_bytes(data)
        extra = ["--out", str(tmp_path / "plots")] if action == "plot" else []
        rc, out, err = run_cli(["log", action, str(path), *extra], capsys)
        assert rc == 1, (name, rc, out, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"marscoax log {action}: {path}: "), (name, err)
        assert "Traceback" not in err
        assert not (tmp_path / "bad.recovered.mcap").exists()


def test_usage_errors_exit_2(capsys) -> None:
    assert cli_main(["log", "summary"]) == 2  # no LOG and no --latest
    with pytest.raises(SystemExit) as exc:
        cli_main(["log", "plot"])
    assert exc.value.code == 2
    capsys.readouterr()


def test_intact_log_summary_and_recover_still_work(tmp_path, capsys) -> None:
    path = tmp_path / "ok.mcap"
    path.write_bytes(good_log())
    rc, out, _ = run_cli(["log", "summary", str(path), "--json"], capsys)
    assert rc == 0 and json.loads(out)["controller_samples"] == 300
    rc, out, _ = run_cli(["log", "recover", str(path)], capsys)
    assert rc == 0 and "intact: nothing dropped" in out


def _messages_per_chunk(data: bytes) -> list[int]:
    from gcs_tools.flightlog.log_check import chunk_records, parse_record

    return [sum(1 for op, _ in chunk_records(parse_record(op, data[off + 9:off + 9 + n])) if op == 0x05)
            for off, op, n in _records(data) if op == 0x06]


def test_recover_reports_exactly_what_it_dropped(tmp_path, capsys) -> None:
    """A bit flip in chunk 3's compressed data: that chunk's messages are dropped, counted, and
    the file is not called intact (old code: "(intact)" with the messages silently gone)."""
    good = good_log()
    recs = [r for r in _records(good) if r[1] == 0x06]
    per_chunk = _messages_per_chunk(good)
    off, _, n = recs[3]
    bad = bytearray(good)
    bad[off + 9 + n - 3] ^= 0x01
    src = tmp_path / "flip.mcap"
    src.write_bytes(bytes(bad))
    rep = recover(str(src), str(tmp_path / "out.mcap"))
    assert rep.chunks_dropped == 1 and rep.chunks == len(recs) - 1 and not rep.intact
    assert rep.messages == sum(per_chunk) - per_chunk[3]
    with open(tmp_path / "out.mcap", "rb") as f:
        assert make_reader(f).get_summary().statistics.message_count == rep.messages
    rc, out, _ = run_cli(["log", "recover", str(src), "-o", str(tmp_path / "o2.mcap")], capsys)
    assert rc == 0 and "1 corrupt chunks" in out and "intact" not in out


def test_recover_counts_messages_whose_channel_was_lost(tmp_path) -> None:
    """The first chunk declares the channels; corrupting it orphans later messages on those
    channels: each one is counted as dropped."""
    good = good_log()
    off, _, n = next(r for r in _records(good) if r[1] == 0x06)
    bad = bytearray(good)
    bad[off + 9 + n - 3] ^= 0x01
    src = tmp_path / "orphans.mcap"
    src.write_bytes(bytes(bad))
    rep = recover(str(src), str(tmp_path / "out.mcap"))
    total = sum(_messages_per_chunk(good))
    assert rep.messages_dropped > 0 and not rep.intact
    assert rep.messages + rep.messages_dropped == total - _messages_per_chunk(good)[0]


def test_recover_empty_and_garbage_refused_not_negative(tmp_path) -> None:
    """Old code: "-8 bytes dropped" and rc 0 for an empty file."""
    for data in (b"", MAGIC, b"not an mcap file at all" * 10):
        src = tmp_path / "x.mcap"
        src.write_bytes(data)
        with pytest.raises(LogFileError):
            recover(str(src), str(tmp_path / "out.mcap"))
        assert not (tmp_path / "out.mcap").exists()


def test_truncated_recover_keeps_the_complete_prefix(tmp_path) -> None:
    good = good_log()
    src = tmp_path / "cut.mcap"
    src.write_bytes(good[: len(good) * 2 // 3])
    rep = recover(str(src), str(tmp_path / "out.mcap"))
    assert not rep.had_footer and rep.bytes_dropped > 0 and rep.messages > 0 and not rep.intact
    assert rep.bytes_read + rep.bytes_dropped == src.stat().st_size


def test_compression_bomb_is_refused_in_bounded_memory(tmp_path) -> None:
    """A 65 KB file whose chunk inflates to 2 GiB: summary and recover refuse it with at most
    ~100 MB RSS (old code: recover grew to 2.1 GB and reported rc 0)."""
    src = tmp_path / "bomb.mcap"
    src.write_bytes(zstd_bomb(2**31, declared=1000))
    assert src.stat().st_size < 70_000
    for action in ("recover", "summary"):
        p = subprocess.run([sys.executable, "-c", (
            # VmHWM: this process image's peak RSS (ru_maxrss would carry pytest's over the exec)
            "import re, sys; from gcs_tools.cli import main; rc = main(sys.argv[1:]); "
            "print(re.search(r'VmHWM:\\s+(\\d+)', open('/proc/self/status').read()).group(1), file=sys.stderr); "
            "sys.exit(rc)"),
            "log", action, str(src)], cwd=REPO, capture_output=True, text=True, timeout=120,
            env=dict(os.environ, PYTHONPATH=str(REPO)))
        lines = p.stderr.strip().splitlines()
        assert p.returncode == 1 and "zstd frame claims" in lines[0], p.stderr
        assert int(lines[-1]) < 150_000, f"{action}: {lines[-1]} KB max RSS"


def test_fuzz_log_tools_never_raise(tmp_path, capsys) -> None:
    """Seeded fuzz (bounded: 15 s): random bit flips, byte runs, truncations and record-length
    rewrites of a real log. summary and recover answer rc 0 or 1, never raise; a refusal is one
    line. (Old code: the first few cases raise.)"""
    good = good_log(120)
    recs = _records(good)
    rng = random.Random(13)
    deadline = time.monotonic() + 15.0
    cases = 0
    while time.monotonic() < deadline and cases < 400:
        data = bytearray(good)
        kind = rng.randrange(4)
        if kind == 0:
            for _ in range(rng.randint(1, 8)):
                data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
        elif kind == 1:
            at = rng.randrange(len(data))
            data[at:at + rng.randint(1, 64)] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 64)))
        elif kind == 2:
            data = data[: rng.randrange(len(data))]
        else:
            off, _, _ = rng.choice(recs)
            struct.pack_into("<Q", data, off + 1, rng.choice([0, 1, 2**31, 2**63, rng.randrange(2**20)]))
        path = tmp_path / "fuzz.mcap"
        path.write_bytes(bytes(data))
        for argv in (["log", "summary", str(path), "--json"],
                     ["log", "recover", str(path), "-o", str(tmp_path / "fuzz.out.mcap")]):
            rc, _out, err = run_cli(argv, capsys)
            assert rc in (0, 1), (argv, rc, err)
            if rc == 1:
                assert len(err.strip().splitlines()) == 1, err
        cases += 1
    assert cases >= 20
