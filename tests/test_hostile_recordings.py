"""Recordings made to hurt (issue 23): decompression bombs, fake chunk headers, a flipped length bit and metadata
that is not what it says. Every one is reported as what it is, in bounded time and memory, and never stops the
rest of a file (or folder) being read."""

from __future__ import annotations

import json
import os
import resource
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.data_stream import RecordBuilder
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, Message, Metadata, MetadataIndex, Statistics
from mcap.writer import CompressionType, Writer

from hulc2_app.record import schemas
from hulc2_app.record.reader import Recording
from hulc2_app.record.recorder import RecordingError
from hulc2_app.record.recovery import recover, recover_all
from hulc2_app.record.salvage import MAGIC, MAX_CHUNK_BYTES, Damage, walk_file
from hulc2_app.record.session import EnvRecording
from hulc2_app.record.summary import inspect
from hulc2_app.tasks.play import scripted_play

FRAMES = 150  # ten chunks of 15 frames
CHUNK_FRAMES = 15
BOMB = 512 << 20  # what the hostile test's chunk declared: 8x the bound
CHILD_MEMORY = 3 << 30  # address space a child may take: a bomb that goes off fails there, not on the machine
CHILD_TIMEOUT_S = 60  # a bomb that goes off takes minutes: a child past this fails the test
FAST_S = 5.0  # what one look at one crafted file may take


@pytest.fixture(scope="module")
def finished(render_env, tmp_path_factory) -> Path:
    """Ten seconds of scripted play, recorded and finalised."""
    session = EnvRecording(render_env, tmp_path_factory.mktemp("hostile"), source="scripted", seed=5, name="ten")
    scripted_play(render_env, FRAMES, 5, on_step=session.step, on_reset=session.start)
    return session.close()


def _metadata(path: Path) -> dict[str, str]:
    with open(path, "rb") as f:
        return next(dict(m.metadata) for m in make_reader(f).iter_metadata() if m.name == schemas.METADATA_NAME)


def _records(*records) -> bytes:
    builder = RecordBuilder()
    for record in records:
        record.write(builder)
    return builder.end()


def _zstd_bomb(size: int, content_size: int | None = None) -> bytes:
    """A valid zstd frame of `size` zero bytes in run-length blocks: four bytes per 128 KiB."""
    block = 128 << 10
    frame = bytearray(struct.pack("<I", 0xFD2FB528))
    if content_size is None:
        frame += bytes([0x00, 0x38])  # no content size; window 2^17 (one block)
    else:
        frame += bytes([0xC0, 0x38]) + struct.pack("<Q", content_size)  # an 8-byte content size
    count = size // block
    for i in range(count):
        last = int(i == count - 1)
        frame += (last | 1 << 1 | block << 3).to_bytes(3, "little") + b"\x00"  # RLE block of `block` zeros
    return bytes(frame)


def _bomb_chunk(declared: int, data: bytes, start: int, crc: int = 0) -> Chunk:
    return Chunk(compression="zstd", data=data, message_start_time=start, message_end_time=start + 10**9,
                 uncompressed_crc=crc, uncompressed_size=declared)


def _part_with(metadata: dict[str, str], *chunks: Chunk) -> bytes:
    """An unfinished recording (no summary) made of the given chunks."""
    return MAGIC + _records(Header("", "hostile"), Metadata(schemas.METADATA_NAME, metadata), *chunks)


def _finished_with(metadata: dict[str, str], chunk: Chunk, index_declares: int) -> bytes:
    """A finalised recording with a summary whose one chunk is the given one; its index declares index_declares."""
    head = MAGIC + _records(Header("", "hostile"))
    metadata_offset = len(head)
    head += _records(Metadata(schemas.METADATA_NAME, metadata))
    chunk_offset = len(head)
    data = head + _records(chunk, DataEnd(0))
    channel_id = 1
    summary = _records(
        Channel(id=channel_id, topic=schemas.ROBOT_OBS, message_encoding="json", schema_id=0, metadata={}),
        Statistics(message_count=CHUNK_FRAMES, schema_count=0, channel_count=1, attachment_count=0, metadata_count=1,
                   chunk_count=1, message_start_time=chunk.message_start_time, message_end_time=chunk.message_end_time,
                   channel_message_counts={channel_id: CHUNK_FRAMES}),
        ChunkIndex(message_start_time=chunk.message_start_time, message_end_time=chunk.message_end_time,
                   chunk_start_offset=chunk_offset, chunk_length=len(_records(chunk)), message_index_offsets={},
                   message_index_length=0, compression="zstd", compressed_size=len(chunk.data),
                   uncompressed_size=index_declares),
        MetadataIndex(metadata_offset, len(_records(Metadata(schemas.METADATA_NAME, metadata))), schemas.METADATA_NAME),
    )
    return data + summary + _records(Footer(len(data), 0, 0)) + MAGIC


def _run_child(code: str, *args: str) -> dict:
    """Run code in a fresh interpreter, memory- and time-limited so a bomb that goes off fails the test and not
    the machine; it prints one JSON object, returned with the child's peak memory growth (MB) and wall time."""
    prologue = ("import json, resource, sys, time\n"
                "import hulc2_app.record.recovery\n"  # imports first: their memory is not what is measured
                "_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
                "_t = time.perf_counter()\n")
    epilogue = ("\nout['grew_mb'] = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - _before) / 1024\n"
                "out['wall_s'] = time.perf_counter() - _t\n"
                "print(json.dumps(out))\n")

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (CHILD_MEMORY, CHILD_MEMORY))

    try:
        done = subprocess.run([sys.executable, "-c", prologue + code + epilogue, *args], capture_output=True, text=True,
                              timeout=CHILD_TIMEOUT_S, preexec_fn=limit, env={**os.environ, "MUJOCO_GL": "egl"})
    except subprocess.TimeoutExpired:
        pytest.fail(f"reading the crafted files took over {CHILD_TIMEOUT_S} s")
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.splitlines()[-1])


# What the child does with each crafted file: everything that reads one (the summary, `hulc2-app info`, a plain walk,
# recovery) and how long each took.
_LOOK_AT_EVERY_FILE = """
from pathlib import Path
from hulc2_app.record.summary import inspect
from hulc2_app.record.recorder import RecordingError
from hulc2_app.record.recovery import recover, recover_all
from hulc2_app.record.salvage import Damage, walk_file
out = {}
for path in sorted(Path(sys.argv[1]).glob('*.mcap.part')):
    row = out[path.name] = {}
    t = time.perf_counter()
    summary = inspect(path)
    row['inspect'] = [time.perf_counter() - t, summary.damaged, summary.problem]
    t = time.perf_counter()
    summary = inspect(path, verify=True)
    row['verify'] = [time.perf_counter() - t, summary.damaged, summary.problem]
    t = time.perf_counter()
    walked = list(walk_file(path))
    row['walk'] = [time.perf_counter() - t, [r.reason for r in walked if isinstance(r, Damage)],
                   sum(type(r).__name__ == 'Message' for r in walked)]
    copy = path.with_name('copy-' + path.name)
    copy.write_bytes(path.read_bytes())
    t = time.perf_counter()
    try:
        result = recover(copy)
        row['recover'] = [time.perf_counter() - t, result.frames, result.problem]
    except RecordingError as exc:
        row['recover'] = [time.perf_counter() - t, 0, str(exc)]
t = time.perf_counter()
results = recover_all(sys.argv[1])  # start-up
out['recover_all'] = [time.perf_counter() - t, len(results)]
"""


def test_decompression_bombs_are_damage_not_memory(finished, tmp_path):
    """A chunk that declares (or decompresses to) more than any recording holds is damage, found in milliseconds."""
    metadata = _metadata(finished)
    start = int(metadata["start_ns"])
    bombs = {
        "declares-512-mib": _part_with(metadata, _bomb_chunk(BOMB, _zstd_bomb(BOMB), start)),  # the hostile test's file
        "declares-little-holds-512-mib": _part_with(metadata, _bomb_chunk(100_000, _zstd_bomb(BOMB), start)),
        "frame-header-lies": _part_with(metadata, _bomb_chunk(100_000, _zstd_bomb(BOMB, content_size=BOMB), start)),
        "eight-bombs": _part_with(metadata, *[_bomb_chunk(BOMB, _zstd_bomb(BOMB), start + k * 10**9) for k in range(8)]),
        "just-past-the-bound": _part_with(metadata, _bomb_chunk(MAX_CHUNK_BYTES + 1, _zstd_bomb(MAX_CHUNK_BYTES + 2**17),
                                                                start)),
    }
    for name, data in bombs.items():
        assert len(data) < 150_000, name  # a few kB each: "4 GiB per 128 kB of file" before the bound
        (tmp_path / f"{name}{schemas.PART_SUFFIX}").write_bytes(data)
    out = _run_child(_LOOK_AT_EVERY_FILE, str(tmp_path))
    assert out["grew_mb"] < 100, out  # nothing near a bomb's size is ever allocated
    for name in bombs:
        row = out[f"{name}{schemas.PART_SUFFIX}"]
        for step in ("inspect", "verify", "walk", "recover"):
            assert row[step][0] < FAST_S, (name, step, row[step])
        assert row["inspect"][1] and row["verify"][1], (name, row)
        assert "not decoded" in row["verify"][2] or "more than it declares" in row["verify"][2], (name, row)
        assert row["walk"][2] == 0 and row["walk"][1], (name, row)
        assert row["recover"][1] == 0, (name, row)  # nothing in them was a frame
    assert out["recover_all"][0] < FAST_S


_OPEN_FINISHED = """
from pathlib import Path
from hulc2_app.record.reader import Recording
from hulc2_app.record.summary import inspect
from hulc2_app.record.recorder import RecordingError
out = {}
for path in sorted(Path(sys.argv[1]).glob('*.mcap')):
    t = time.perf_counter()
    row = out[path.name] = {'inspect': inspect(path).damaged}
    for what in ('frame', 'iter_frames', 'events'):
        try:
            with Recording(path) as rec:
                if what == 'frame':
                    rec.frame(0)
                elif what == 'iter_frames':
                    list(rec.iter_frames(images=False))
                else:
                    rec.events()
            row[what] = 'read'
        except RecordingError as exc:
            row[what] = str(exc)
    row['s'] = time.perf_counter() - t
"""


def test_a_finished_file_with_a_bomb_chunk_cannot_bomb_frames(finished, tmp_path):
    """Recording reads chunks through the summary's index: neither the index nor the chunk is believed past the bound."""
    metadata = _metadata(finished)
    start = int(metadata["start_ns"])
    crafted = {
        "index-and-chunk-declare-little": (_bomb_chunk(100_000, _zstd_bomb(BOMB), start), 100_000),
        "frame-header-lies": (_bomb_chunk(100_000, _zstd_bomb(BOMB, content_size=BOMB), start), 100_000),
        "chunk-declares-512-mib": (_bomb_chunk(BOMB, _zstd_bomb(BOMB), start), 100_000),
        "index-declares-512-mib": (_bomb_chunk(BOMB, _zstd_bomb(BOMB), start), BOMB),
    }
    for name, (chunk, declared) in crafted.items():
        (tmp_path / f"{name}.mcap").write_bytes(_finished_with(metadata, chunk, declared))
    out = _run_child(_OPEN_FINISHED, str(tmp_path))
    assert out["grew_mb"] < 100, out
    for name in crafted:
        row = out[f"{name}.mcap"]
        assert row["s"] < FAST_S, (name, row)
        for what in ("frame", "iter_frames"):
            assert row[what] != "read" and f"{name}.mcap" in row[what], (name, what, row)
            assert "damaged" in row[what], (name, what, row)
    assert out["index-declares-512-mib.mcap"]["inspect"]  # seen from the summary alone


# ---------------------------------------------------------------- fake chunk headers
def _fake_headers(size: int) -> bytes:
    """size bytes of chunk headers that lead nowhere, of the kinds a search could spend time on."""
    def header(length: int, compression: bytes, declared: int, data_length: int, crc: int = 0xDEADBEEF) -> bytes:
        return (b"\x06" + struct.pack("<QQQQI", length, 0, 1, declared, crc) + struct.pack("<I", len(compression))
                + compression + struct.pack("<Q", data_length))

    mib = 1 << 20
    kinds = [
        header(mib, b"zstd", mib, mib - 44),  # the hostile test's kind: a plausible length, no zstd frame after it
        header(mib, b"", mib - 37, mib - 37) + b"\x06" * 11,  # uncompressed, its lengths disagree; opcodes in its bytes
        header(64 << 10, b"", (64 << 10) - 40, (64 << 10) - 40),  # self-consistent: only its checksum tells it is fake
        header(64 << 10, b"zstd", 64 << 10, (64 << 10) - 44) + b"\x28\xb5\x2f\xfd\x06",  # starts like a zstd frame
    ]
    share = size // len(kinds)
    return b"".join((kind * (share // len(kind) + 1))[:share] for kind in kinds)


_TIME_ONE_FILE = """
from hulc2_app.record.summary import inspect
from hulc2_app.record.recorder import RecordingError
from hulc2_app.record.recovery import recover
from hulc2_app.record.salvage import walk_file
path = sys.argv[1]
t = time.perf_counter()
walked = list(walk_file(path))
out = {'walk': time.perf_counter() - t, 'damage': [r.reason for r in walked if type(r).__name__ == 'Damage']}
t = time.perf_counter()
out['problem'] = inspect(path, verify=True).problem
out['verify'] = time.perf_counter() - t
t = time.perf_counter()
try:
    out['frames'] = recover(path).frames
except RecordingError as exc:
    out['frames'], out['refused'] = 0, str(exc)
out['recover'] = time.perf_counter() - t
"""


def test_salvage_is_linear_in_file_size(finished, tmp_path):
    """50 MB of fake chunk headers: walked, verified and recovered in seconds (it was quadratic: 32 s for 6 MB)."""
    path = tmp_path / f"fake{schemas.PART_SUFFIX}"
    head = MAGIC + _records(Header("", "hostile"), Metadata(schemas.METADATA_NAME, _metadata(finished)))
    path.write_bytes(head + _fake_headers(50 << 20))
    out = _run_child(_TIME_ONE_FILE, str(path))
    for step in ("walk", "verify", "recover"):
        assert out[step] < 2 * FAST_S, (step, out)
    assert out["damage"] and out["problem"], out
    assert out["grew_mb"] < 300, out


def test_a_recording_after_megabytes_of_fake_headers_is_found(finished, tmp_path):
    """Fake headers cost the search next to nothing, so the real chunks after them are still reached."""
    data = finished.read_bytes()
    chunks = _chunk_offsets(data)
    path = tmp_path / f"glued{schemas.PART_SUFFIX}"
    junk = _fake_headers(40 << 20)[: 20 << 20]  # the kinds whose fields disagree: rejected without reading them
    path.write_bytes(data[: chunks[0]] + junk + data[chunks[0]:])
    out = _run_child(_TIME_ONE_FILE, str(path))
    assert out["frames"] == FRAMES, out
    for step in ("walk", "verify", "recover"):
        assert out[step] < 2 * FAST_S, (step, out)


# ---------------------------------------------------------------- a flipped length bit
def _chunk_offsets(data: bytes) -> list[int]:
    offsets, pos = [], len(MAGIC)
    while pos < len(data) and data[pos] != 0x0F:
        if data[pos] == 0x06:
            offsets.append(pos)
        pos += 9 + int.from_bytes(data[pos + 1:pos + 9], "little")
    return offsets


@pytest.mark.parametrize("field", ["record length", "data length", "message index length"])
def test_one_flipped_bit_in_a_length_field_loses_no_frame(finished, tmp_path, field):
    """Every one of the 64 bits of a middle chunk's length fields (the record's, its data's) or of the message index
    after it, flipped: recovery keeps every frame (the brief asked for at most the chunk's own second). It used to
    trust the length and drop up to 13 s after it."""
    data = finished.read_bytes()
    chunk = _chunk_offsets(data)[4]  # frames 60-74
    assert data[chunk + 9 + 28:chunk + 9 + 32] == b"\x04\x00\x00\x00"  # zstd, as the offsets below assume
    index = chunk + 9 + int.from_bytes(data[chunk + 1:chunk + 9], "little")
    assert data[index] == 0x07
    at = {"record length": chunk + 1, "data length": chunk + 9 + 28 + 4 + len(b"zstd"), "message index length": index + 1}
    started = time.perf_counter()
    for bit in range(64):
        flipped = bytearray(data)
        flipped[at[field] + bit // 8] ^= 1 << (bit % 8)
        path = tmp_path / f"bit{bit}.mcap"
        path.write_bytes(bytes(flipped))
        result = recover(path)  # a finished file: only if verifying it finds the damage
        assert result.frames == FRAMES and result.lost == [], (bit, result.describe())
        with Recording(path) as rec:
            assert rec.frame(len(rec) - 1)["frame"] == len(rec) - 1
        path.unlink()
    assert time.perf_counter() - started < 20


# ---------------------------------------------------------------- metadata that is not what it says
def _copy_with(source: Path, destination: Path, metadata: dict[str, str | None] | None = None,
               events: list[bytes] = ()) -> Path:
    """source rewritten (its first two seconds) with metadata fields changed (None: removed) and extra /events
    messages: what a file edited or made by someone else can hold."""
    with open(source, "rb") as f, open(destination, "wb") as out:
        reader = make_reader(f)
        summary = reader.get_summary()
        writer = Writer(out, compression=CompressionType.ZSTD, chunk_size=64 << 10)  # several chunks, as ours are
        writer.start(profile="", library="hostile")
        schema_ids = {sid: writer.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()}
        channel_ids = {cid: writer.register_channel(c.topic, c.message_encoding, schema_ids.get(c.schema_id, 0), c.metadata)
                       for cid, c in summary.channels.items()}
        for record in reader.iter_metadata():
            fields = dict(record.metadata)
            for key, value in (metadata or {}).items() if record.name == schemas.METADATA_NAME else ():
                if value is None:
                    del fields[key]
                else:
                    fields[key] = value
            writer.add_metadata(record.name, fields)
        start = summary.statistics.message_start_time
        end = start + 2 * 10**9
        last = start
        for _, channel, message in reader.iter_messages(ending_before=end):
            writer.add_message(channel_ids[channel.id], message.log_time, message.data, message.publish_time)
            last = message.log_time
        events_channel = next(cid for cid, c in summary.channels.items() if c.topic == schemas.EVENTS)
        for data in events:
            writer.add_message(channel_ids[events_channel], last, data, last)
        writer.finish()
    return destination


BAD_METADATA = {
    "start_ns not a number": ({"start_ns": "abc"}, "start_ns"),
    "start_ns negative": ({"start_ns": "-5"}, "start_ns"),
    "start_ns a fraction": ({"start_ns": "1.5"}, "start_ns"),
    "start_ns a superscript digit": ({"start_ns": "\u00b2"}, "start_ns"),
    "start_ns past 64 bits": ({"start_ns": str(2**70)}, "start_ns"),
    "cameras not json": ({"cameras": "{not json"}, "cameras"),
    "cameras not an object": ({"cameras": "[1, 2]"}, "cameras"),
    "control_hz tiny": ({"control_hz": "1e-300"}, "control_hz"),
    "control_hz huge": ({"control_hz": "1e6"}, "control_hz"),
    "control_hz zero": ({"control_hz": "0"}, "control_hz"),
    "control_hz nan": ({"control_hz": "nan"}, "control_hz"),
    "control_hz text": ({"control_hz": "fast"}, "control_hz"),
    "control_hz missing": ({"control_hz": None}, "control_hz"),
    "recording_id empty": ({"recording_id": ""}, "recording_id"),
}


@pytest.mark.parametrize("case", list(BAD_METADATA))
def test_unusable_metadata_is_a_recording_error_that_names_the_file_and_the_field(finished, tmp_path, case):
    changes, field = BAD_METADATA[case]
    path = _copy_with(finished, tmp_path / "edited.mcap", changes)
    summary = inspect(path, verify=True)
    assert not summary.damaged and field in summary.problem, summary  # not damage: nothing to recover
    assert summary.duration_s < 3600, summary.duration_s
    with pytest.raises(RecordingError) as opened:
        with Recording(path) as rec:
            rec.frame(0)
            rec.events()
    message = str(opened.value)
    assert "edited.mcap" in message and field in message and "hulc2-app recover" not in message, message
    with pytest.raises(RecordingError) as recovering:  # recovery copies metadata as it is: it says so
        recover(path)
    message = str(recovering.value)
    assert field in message and "complete and valid" not in message, message


@pytest.mark.parametrize("case", ["start_ns not a number", "control_hz tiny", "cameras not json"])
def test_an_unfinished_file_with_unusable_metadata_is_still_recovered(finished, tmp_path, case):
    changes, field = BAD_METADATA[case]
    data = _copy_with(finished, tmp_path / "edited.mcap", changes).read_bytes()
    part = tmp_path / f"cut{schemas.PART_SUFFIX}"
    part.write_bytes(data[: len(data) * 3 // 4])
    result = recover(part)  # was: a ValueError traceback at start-up
    assert result.recovered and result.frames > 0 and field in result.problem, result.describe()
    assert result.lost == []  # without a usable rate or start, frames are numbered as they come


def test_unreadable_events_are_skipped_and_the_rest_kept(finished, tmp_path):
    good = _copy_with(finished, tmp_path / "good.mcap")
    bad = _copy_with(finished, tmp_path / "bad.mcap", events=[b"{not json", b"[1, 2]", b'"text"', b"\xff\xfe",
                                                             json.dumps({"frame": 3, "kind": "gripper_open"}).encode()])
    with Recording(good) as rec:
        kept = rec.events()
    with Recording(bad) as rec:
        assert rec.events() == [*kept, {"frame": 3, "kind": "gripper_open"}]


def test_a_malformed_frame_message_is_not_called_damage(finished, tmp_path):
    """A message whose chunk checks out but whose JSON does not parse was written that way: recovery cannot help."""
    source = tmp_path / "source.mcap"
    with open(finished, "rb") as f, open(source, "wb") as out:
        reader = make_reader(f)
        summary = reader.get_summary()
        writer = Writer(out, compression=CompressionType.ZSTD)
        writer.start(profile="", library="hostile")
        schema_ids = {sid: writer.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()}
        channel_ids = {cid: writer.register_channel(c.topic, c.message_encoding, schema_ids.get(c.schema_id, 0), c.metadata)
                       for cid, c in summary.channels.items()}
        for record in reader.iter_metadata():
            writer.add_metadata(record.name, dict(record.metadata))
        for _, channel, message in reader.iter_messages(ending_before=summary.statistics.message_start_time + 10**9):
            data = b"{not json" if channel.topic == schemas.ROBOT_OBS else message.data
            writer.add_message(channel_ids[channel.id], message.log_time, data, message.publish_time)
        writer.finish()
    with Recording(source) as rec, pytest.raises(RecordingError) as read:
        rec.frame(0, images=False)
    message = str(read.value)
    assert "source.mcap" in message and "robot_obs" in message and "hulc2-app recover" not in message, message


# ---------------------------------------------------------------- paths that are not files
def test_a_symlink_loop_and_a_broken_link_are_named(tmp_path):
    loop = tmp_path / f"loop{schemas.PART_SUFFIX}"
    os.symlink(loop.name, loop)  # a link to itself
    broken = tmp_path / f"broken{schemas.PART_SUFFIX}"
    os.symlink(tmp_path / "gone.mcap", broken)
    for path, words in ((loop, "symlink loop"), (broken, "broken symlink")):
        assert words in inspect(path, verify=True).problem
        with pytest.raises(RecordingError, match=words):
            Recording(path)
        with pytest.raises(RecordingError, match=words):
            recover(path)
    left = {Path(r.original).name: r.left_alone for r in recover_all(tmp_path)}
    assert "symlink loop" in left[loop.name] and "broken symlink" in left[broken.name], left


# ---------------------------------------------------------------- what the bound is measured against
def test_our_chunks_are_far_under_the_bound(finished):
    """The bound is hundreds of times the largest chunk a recording of ours holds (one second, both cameras)."""
    data = finished.read_bytes()
    largest = max(struct.unpack_from("<Q", data, pos + 9 + 16)[0] for pos in _chunk_offsets(data))
    assert largest * 100 < MAX_CHUNK_BYTES, largest


def test_lz4_and_uncompressed_chunks_are_read(tmp_path):
    """Chunks other recorders write (lz4, none) are decompressed under the same bound."""
    for compression in (CompressionType.LZ4, CompressionType.NONE):
        path = tmp_path / f"{compression.name}.mcap"
        with open(path, "wb") as out:
            writer = Writer(out, compression=compression, chunk_size=1000)
            writer.start()
            channel = writer.register_channel("/x", "json", 0)
            for k in range(50):
                writer.add_message(channel, k, json.dumps({"k": k}).encode() * 20, k)
            writer.finish()
        walked = list(walk_file(path))
        assert not [r for r in walked if isinstance(r, Damage)]
        assert sum(isinstance(r, Message) for r in walked) == 50
        assert not inspect(path, verify=True).damaged
