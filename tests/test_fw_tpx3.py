"""Timepix3 raw packet codec: round trips, real files, rollovers, chunked decoding, errors."""

from __future__ import annotations

from pathlib import Path

import numba
import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given
from hypothesis import strategies as st

from rfpmt.firmware_models import tpx3
from rfpmt.firmware_models.errors import CorruptPacketError, FirmwareValueError

REAL_FILE = "greg_220ms_TDC_GDC_enabled_20230214_3.tpx3"
ROLLOVER_FILE = "rollover_test_data.tpx3"
M30 = (1 << 30) - 1


def _hits_from_coarse(
    coarse: npt.NDArray[np.int64], rng: np.random.Generator
) -> tuple[npt.NDArray[np.uint64], dict[str, npt.NDArray[np.int64]]]:
    """Pixel packets whose extended coarse times are ``coarse`` (25 ns ticks)."""
    n = len(coarse)
    fields = {
        "col": rng.integers(0, 256, n),
        "row": rng.integers(0, 256, n),
        "tot": rng.integers(0, 1024, n),
        "ftoa": rng.integers(0, 16, n),
        "toa": coarse & 0x3FFF,
        "spidr": (coarse & M30) >> 14,
    }
    return tpx3.encode_hits(**fields), fields


def _fine_steps(hits: npt.NDArray[np.void]) -> npt.NDArray[np.int64]:
    """Hit times in whole fine steps of 1.5625 ns, checked to be exact (the decoder computes
    ``time`` as an integer number of steps times 1.5625 ns, exact below 2^53)."""
    steps = (hits["time"] / tpx3.FTOA_STEP).astype(np.int64)
    np.testing.assert_array_equal(steps * tpx3.FTOA_STEP, hits["time"])
    return steps


# --- real files --------------------------------------------------------------------------


def test_real_file_facts(tpx3_dir: Path) -> None:
    data = tpx3.decode_records(tpx3_dir / REAL_FILE)
    assert len(data.hits) == 365
    assert len(data.tdc) == 13291
    assert len(data.gtime) == 1712
    first, last = data.hits[0], data.hits[-1]
    assert (first["tot"], first["toa"], first["ftoa"]) == (2, 1293, 4)
    assert (last["tot"], last["toa"], last["ftoa"]) == (43, 14683, 11)
    hits = tpx3.decode_file(tpx3_dir / REAL_FILE)
    np.testing.assert_array_equal(hits, data.hits)
    # TDC triggers: 60 Hz source, consecutive counters, times increasing across the two
    # 107.37 s rollovers of the 35-bit TDC clock inside the file
    period = np.median(np.diff(data.tdc["time"]))
    assert period == pytest.approx(1e9 / 60, rel=1e-3)
    assert np.all(np.diff(data.tdc["ticks"]) >= 0)
    assert data.tdc["time"][-1] - data.tdc["time"][0] > tpx3.TDC_ROLLOVER
    # all pixel hits lie inside the span of the trigger train on the same time base
    assert data.tdc["time"][0] < data.hits["time"].min() < data.hits["time"].max()
    assert data.hits["time"].max() < data.tdc["time"][-1] + period


def test_rollover_file(tpx3_dir: Path) -> None:
    """The file straddles the 30-bit rollover, with hits out of order on both sides.

    The expected extended coarse times (25 ns) are the ones its authors built it for: hits
    before the rollover stay in epoch 0 even when read after later hits, hits after it move
    to epoch 1.
    """
    hits = tpx3.decode_file(tpx3_dir / ROLLOVER_FILE)
    late = [262143, 4194303, 67108863, 201326591]
    early = [1006649343, 1069563903, 1073741823]
    epoch1 = 1 << 30
    expected = np.array(
        early
        + [x + epoch1 for x in late]
        + [x + epoch1 for x in [262143, 268435455, 4194303, 67108863, 134217727, 201326591]]
        + [x + epoch1 for x in late]
        + early
        + [x + epoch1 for x in [262143, 4194303, 67108863, 134217727, 201326591, 268435455]]
    )
    coarse = (_fine_steps(hits) + hits["ftoa"]) // 16
    np.testing.assert_array_equal(coarse, expected)
    np.testing.assert_allclose(hits["time"], 25.0 * expected - 1.5625 * hits["ftoa"])


def test_real_file_in_small_blocks(tpx3_dir: Path) -> None:
    whole = tpx3.decode_records(tpx3_dir / REAL_FILE)
    parts = list(tpx3.iter_decode(tpx3_dir / REAL_FILE, block_bytes=4093))
    joined = tpx3.Tpx3Data.concatenate(parts)
    for name in ("hits", "tdc", "gtime", "control"):
        np.testing.assert_array_equal(getattr(joined, name), getattr(whole, name))


# --- round trips -------------------------------------------------------------------------


@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 300),
    start=st.integers(0, 3 << 30),
    step=st.sampled_from([1, 1 << 12, 1 << 20, 1 << 27]),
    chunk_words=st.integers(1, 64),
    chip=st.integers(0, 255),
)
def test_hits_round_trip(
    seed: int, n: int, start: int, step: int, chunk_words: int, chip: int
) -> None:
    """encode -> frame -> decode returns the raw fields and the extended time.

    Times go forward by up to ``step`` ticks and back by up to half of it (out-of-order
    readout), always far inside the +-2^29 window, so every rollover is resolved.
    """
    rng = np.random.default_rng(seed)
    steps = rng.integers(-step // 2, step + 1, n)
    steps[0] = 0
    coarse = start + np.cumsum(steps)
    coarse -= min(0, int(coarse.min()))
    words, fields = _hits_from_coarse(coarse, rng)
    stream = tpx3.frame_chunks(words, chip=chip, chunk_bytes=8 * chunk_words)
    hits = tpx3.decode_bytes(stream).hits
    for key, value in fields.items():
        np.testing.assert_array_equal(hits[key], value)
    assert np.all(hits["chip"] == chip)
    first_epoch = (int(coarse[0]) >> 30) << 30  # the decoder starts in epoch 0
    expected = 16 * (coarse - first_epoch) - fields["ftoa"]
    np.testing.assert_array_equal(_fine_steps(hits), expected)


@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 200))
def test_mixed_stream_round_trip(seed: int, n: int) -> None:
    """Hits, TDC and global-time words interleaved keep one time base."""
    rng = np.random.default_rng(seed)
    # 3.125 ns ticks from the clock reset; steps up to 2^28 cross both rollovers in long runs
    truth = np.cumsum(rng.integers(0, 1 << 28, n))
    is_tdc = rng.random(n) < 0.3
    pixel_words, fields = _hits_from_coarse(truth[~is_tdc] >> 3, rng)
    stamps = rng.integers(1, 13, int(is_tdc.sum()))
    triggers = rng.integers(0, 4096, int(is_tdc.sum()))
    tdc_words = tpx3.encode_tdc(truth[is_tdc] & ((1 << 35) - 1), stamps, triggers, "tdc2_fall")
    words = np.empty(n, dtype=np.uint64)
    words[~is_tdc] = pixel_words
    words[is_tdc] = tdc_words
    gtime = tpx3.encode_global_time([(1 << 47) + 5], [77])
    stream = np.concatenate([gtime, words]).astype("<u8").tobytes()
    data = tpx3.decode_bytes(stream, framed=False, chip=3)
    assert len(data.hits) + len(data.tdc) == n
    np.testing.assert_array_equal(data.tdc["stamp"], stamps)
    np.testing.assert_array_equal(data.tdc["trigger"], triggers)
    assert np.all(data.tdc["kind"] == tpx3.TDC_KINDS["tdc2_fall"])
    # one time base: TDC ticks (3.125 ns) and pixel ticks (1.5625 ns) follow the truth
    np.testing.assert_array_equal(data.tdc["ticks"], truth[is_tdc])
    np.testing.assert_array_equal(
        _fine_steps(data.hits), 16 * (truth[~is_tdc] >> 3) - fields["ftoa"]
    )
    np.testing.assert_allclose(
        data.tdc["time"], 3.125 * truth[is_tdc] + 3.125 / 12 * (stamps - 1), rtol=1e-15
    )
    assert list(data.gtime["kind"]) == [tpx3.GTIME_LOW, tpx3.GTIME_HIGH]
    assert list(data.gtime["value"]) == [5, 1 << 15]
    assert np.all(data.gtime["spidr"] == 77)
    assert np.all(data.hits["chip"] == 3)


def test_generated_file_in_chunks_equals_one_shot(tmp_path: Path) -> None:
    rng = np.random.default_rng(11)
    coarse = np.cumsum(rng.integers(0, 1 << 22, 20_000))  # ~4 rollovers of 30 bits
    words, _ = _hits_from_coarse(coarse, rng)
    tdc = tpx3.encode_tdc(np.arange(0, 1 << 35, 1 << 29), 1, 0)
    path = tmp_path / "run.tpx3"
    path.write_bytes(
        tpx3.frame_chunks(words[:10_000], chip=1)
        + tpx3.frame_chunks(tdc, chip=0)
        + tpx3.frame_chunks(words[10_000:], chip=2, chunk_bytes=8000)
    )
    whole = tpx3.decode_records(path)
    for block in (8, 1000, 4099, 1 << 16):
        joined = tpx3.Tpx3Data.concatenate(list(tpx3.iter_decode(path, block_bytes=block)))
        for name in ("hits", "tdc", "gtime", "control"):
            np.testing.assert_array_equal(getattr(joined, name), getattr(whole, name))
    assert len(whole.hits) == 20_000
    assert np.all(np.diff(_fine_steps(whole.hits) + whole.hits["ftoa"]) >= 0)


@pytest.mark.parametrize("chunk_bytes", [96, 8 * 64])
def test_kernel_matches_python_form(chunk_bytes: int) -> None:
    """Compiled and pure Python, on short chunks and on long ones with runs of hits."""
    rng = np.random.default_rng(5)
    coarse = np.cumsum(rng.integers(0, 1 << 27, 60))
    words, _ = _hits_from_coarse(coarse, rng)
    mixed = np.concatenate(
        [words[:30], tpx3.encode_tdc([5, 9], [1, 12], [1, 2]), tpx3.encode_global_time([3], [4])]
    )
    mixed = np.concatenate([mixed, np.array([0x71B0 << 48], dtype=np.uint64), words[30:]])
    stream = np.frombuffer(tpx3.frame_chunks(mixed, chip=7, chunk_bytes=chunk_bytes), dtype="<u8")
    results = []
    for function in (tpx3._decode_kernel, tpx3._decode_kernel.py_func):
        outputs = [np.zeros(len(stream), dtype) for _, dtype in tpx3._KINDS]
        hits, tdc, gtime, control = outputs
        counts = np.zeros(4, dtype=np.int64)
        state = np.zeros(tpx3._S_LEN, dtype=np.int64)
        status = function(
            stream.view(np.int64),
            True,
            state,
            hits.view(np.int64),
            *(tdc[name] for name in tpx3.TDC_DTYPE.names or ()),
            *(gtime[name] for name in tpx3.GTIME_DTYPE.names or ()),
            *(control[name] for name in tpx3.CONTROL_DTYPE.names or ()),
            counts,
        )
        results.append((status, state, counts, outputs))
    (s1, st1, c1, o1), (s2, st2, c2, o2) = results
    assert s1 == s2 == 0
    np.testing.assert_array_equal(st1, st2)
    np.testing.assert_array_equal(c1, [60, 2, 2, 1])
    np.testing.assert_array_equal(c1, c2)
    for a, b in zip(o1, o2, strict=True):
        np.testing.assert_array_equal(a, b)


def test_hit_run_kernel_matches_python_form() -> None:
    """The run decoder stops at the first word of another kind and continues the epochs."""
    rng = np.random.default_rng(21)
    words, _ = _hits_from_coarse(np.cumsum(rng.integers(0, 1 << 28, 50)), rng)
    stream = np.concatenate([words[:40], tpx3.encode_tdc([7], [3], [0]), words[40:]])
    results = []
    for function in (tpx3._decode_hits, tpx3._decode_hits.py_func):
        hits = np.zeros(50, dtype=tpx3.HIT_DTYPE)
        stop, ext25, prev30, rows = function(
            stream.view(np.int64), 3, 45, 9, 1 << 30, 5, hits.view(np.int64), np.uint64(2),
        )  # fmt: skip
        results.append(((int(stop), int(ext25), int(prev30), int(rows)), hits))
    (state1, hits1), (state2, hits2) = results
    assert state1 == state2
    assert state1[0] == 40  # stopped at the TDC word
    assert state1[3] == 2 + 37
    np.testing.assert_array_equal(hits1, hits2)
    assert np.all(hits1["chip"][2:39] == 9)
    assert np.all(hits1["time"][:2] == 0)  # rows before nh untouched


@pytest.mark.parametrize("position", [0, 17, 299])
def test_bad_word_after_a_run_of_hits(position: int) -> None:
    """A bad word that ends a run of hits in a 300-word chunk stops the decoder there."""
    words, _ = _hits_from_coarse(np.arange(300) * 7, np.random.default_rng(3))
    words[position + 1 :] = 0x61 << 56  # later bad words must not be reported
    words[position] = 0x1 << 60
    stream = tpx3.frame_chunks(words, chip=2)
    with pytest.raises(CorruptPacketError, match=rf"byte offset {8 * (position + 1)}: unknown"):
        tpx3.decode_bytes(stream)


def test_long_chunks_of_hits_only_and_mixed() -> None:
    """Chunks of only hits (vectorised count, no per-word check) and long mixed chunks decode
    like short chunks of the same packets."""
    rng = np.random.default_rng(8)
    words, fields = _hits_from_coarse(np.cumsum(rng.integers(0, 1 << 20, 5000)), rng)
    words = np.concatenate([words[:2000], tpx3.encode_tdc([1, 2, 3], 4, 5), words[2000:]])
    long_chunks = tpx3.decode_bytes(tpx3.frame_chunks(words, chip=1))
    short_chunks = tpx3.decode_bytes(tpx3.frame_chunks(words, chip=1, chunk_bytes=8 * 5))
    for name in ("hits", "tdc", "gtime", "control"):
        np.testing.assert_array_equal(getattr(long_chunks, name), getattr(short_chunks, name))
    np.testing.assert_array_equal(long_chunks.hits["col"], fields["col"])
    assert len(long_chunks.tdc) == 3


def test_reused_buffers_give_the_same_records(tmp_path: Path) -> None:
    """``reuse_buffers``: blocks are views of one set of arrays (each overwritten by the
    next), with the records of the fresh decode."""
    rng = np.random.default_rng(12)
    words, _ = _hits_from_coarse(np.cumsum(rng.integers(0, 1 << 22, 6000)), rng)
    path = tmp_path / "run.tpx3"
    path.write_bytes(
        tpx3.frame_chunks(words[:3000], chip=1)
        + tpx3.frame_chunks(tpx3.encode_tdc(np.arange(40) << 20, 1, 0), chip=0)
        + tpx3.frame_chunks(words[3000:], chip=2)
    )
    fresh = list(tpx3.iter_decode(path, block_bytes=8000))
    copies = []
    shared = 0  # blocks whose hits lie in the arrays of the block before
    previous = np.empty(0, dtype=tpx3.HIT_DTYPE)
    for block in tpx3.iter_decode(path, block_bytes=8000, reuse_buffers=True):
        shared += bool(np.shares_memory(block.hits, previous))
        previous = block.hits
        copies.append(_copy(block))
    # an array is replaced only when a block has more words than any before it
    assert len(copies) - 4 <= shared < len(copies)
    assert len(copies) == len(fresh) > 3
    for mine, theirs in zip(copies, fresh, strict=True):
        for name in ("hits", "tdc", "gtime", "control"):
            np.testing.assert_array_equal(getattr(mine, name), getattr(theirs, name))


def _copy(data: tpx3.Tpx3Data) -> tpx3.Tpx3Data:
    """A copy of decoded records that no later block can overwrite."""
    return tpx3.Tpx3Data(data.hits.copy(), data.tdc.copy(), data.gtime.copy(), data.control.copy())


# --- errors ------------------------------------------------------------------------------


def _stream(n: int = 4) -> bytes:
    words, _ = _hits_from_coarse(np.arange(n) * 100, np.random.default_rng(0))
    return tpx3.frame_chunks(words, chip=0)


def test_truncated_word() -> None:
    data = _stream()
    with pytest.raises(CorruptPacketError, match=r"truncated at byte offset 32: 5 bytes"):
        tpx3.decode_bytes(data[:37])


def test_truncated_chunk() -> None:
    with pytest.raises(CorruptPacketError, match=r"offset 24: the last chunk misses 16 bytes"):
        tpx3.decode_bytes(_stream()[:24])


def test_missing_header_in_framed_stream() -> None:
    data = _stream() + b"XPX3" + bytes(4)
    with pytest.raises(CorruptPacketError, match=r"byte offset 40: expected a chunk header"):
        tpx3.decode_bytes(data)


def test_bad_chunk_size() -> None:
    header = b"TPX3\x00\x00" + (12).to_bytes(2, "little")
    with pytest.raises(CorruptPacketError, match=r"offset 0: chunk size is not a multiple of 8"):
        tpx3.decode_bytes(header + bytes(16))


@pytest.mark.parametrize(
    ("word", "message"),
    [
        (0x1 << 60, "unknown packet type.*type 0x1"),
        (0xA << 60, "unknown packet type.*type 0xa"),
        (0x61 << 56, "TDC sub-type"),
        ((0x6F << 56) | (13 << 5), "TDC fine stamp is above 12"),
        (0x46 << 56, "global-time sub-type"),
    ],
)
def test_corrupt_packets_report_offset(word: int, message: str) -> None:
    good = np.frombuffer(_stream(3), dtype="<u8")[1:]
    words = np.concatenate([good, np.array([word], dtype=np.uint64), good])
    with pytest.raises(CorruptPacketError, match=r"byte offset 32: " + message):
        tpx3.decode_bytes(tpx3.frame_chunks(words))
    with pytest.raises(CorruptPacketError, match=r"byte offset 24: " + message):
        tpx3.decode_bytes(words.tobytes(), framed=False)


def test_encoder_rejects_out_of_range_fields() -> None:
    with pytest.raises(FirmwareValueError, match=r"col must be in 0..255; got values in 0..256"):
        tpx3.encode_hits([0, 256], 0, 0, 0, 0, 0)
    with pytest.raises(FirmwareValueError, match=r"stamp must be in 1..12"):
        tpx3.encode_tdc(0, 0, 0)
    with pytest.raises(FirmwareValueError, match=r"kind must be one of"):
        tpx3.encode_tdc(0, 1, 0, kind="tdc3")
    with pytest.raises(FirmwareValueError, match=r"chunk_bytes must be a multiple of 8"):
        tpx3.frame_chunks(np.zeros(2, dtype=np.uint64), chunk_bytes=12)
    with pytest.raises(FirmwareValueError, match=r"chip must be in 0..255; got 300"):
        tpx3.Decoder(chip=300)
    with pytest.raises(FirmwareValueError, match=r"block_bytes must be >= 8; got 4"):
        next(tpx3.iter_decode("unused.tpx3", block_bytes=4))


def test_empty_stream() -> None:
    data = tpx3.decode_bytes(b"")
    assert data.n_packets == 0
    assert data.hits.dtype == tpx3.HIT_DTYPE


def test_float_bits_in_python_and_in_kernels() -> None:
    """The decoder stores times as their IEEE bits; compiled and Python forms agree."""

    @numba.njit
    def compiled(value: float) -> int:
        return int(tpx3._float_bits(value))

    for value in np.array([0.0, -0.0, 1.5625, -3.0e9, 2.0**53, np.inf]):
        expected = value.view(np.int64)
        assert tpx3._float_bits(float(value)) == compiled(float(value)) == expected
