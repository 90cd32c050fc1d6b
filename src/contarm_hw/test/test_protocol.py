"""Protocol 1.0 codec and AX-12 units: datasheet vectors and property tests."""
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contarm_hw import control_table as ct
from contarm_hw import protocol as p


def test_datasheet_vectors():
    # AX-12 e-Manual, "Communication Protocol 1.0" examples
    assert p.ping(1) == bytes.fromhex("ffff010201fb")
    assert p.read(1, 0x2B, 1) == bytes.fromhex("ffff0104022b01cc")          # read the temperature of id 1
    assert p.write(0xFE, 0x03, b"\x01") == bytes.fromhex("fffffe0403030 1f6".replace(" ", ""))  # set id 1
    rows = {0: bytes.fromhex("10005001"), 1: bytes.fromhex("20026003"), 2: bytes.fromhex("30007001"),
            3: bytes.fromhex("20028003")}
    expected = "fffffe18831e04" + "0010005001" + "0120026003" + "0230007001" + "0320028003" + "12"
    assert p.sync_write(0x1E, 4, rows) == bytes.fromhex(expected)
    assert p.parse_sync_write(p.sync_write(0x1E, 4, rows)[5:-1]) == (0x1E, rows)
    (status,) = p.PacketParser().feed(bytes.fromhex("ffff01020 0fc".replace(" ", "")))  # status: no error
    assert (status.ident, status.code, status.params) == (1, 0, b"")


def test_error_bits_and_text():
    assert p.error_text(p.ERROR_OVERLOAD | p.ERROR_INPUT_VOLTAGE) == "input voltage, overload"
    assert p.error_text(0) == "none"
    assert p.ALARM_ERRORS & p.ERROR_OVERHEATING and not p.ALARM_ERRORS & p.ERROR_CHECKSUM


@pytest.mark.parametrize("call", [lambda: p.ping(0xFF), lambda: p.instruction(1, 0x99),
                                  lambda: p.status(1, 0x80), lambda: p.u16(70000),
                                  lambda: p.sync_write(30, 2, {1: b"\x00"}), lambda: p.read(1, 300, 1),
                                  lambda: p.parse_sync_write(b"\x1e\x02\x01\x00")])
def test_bad_packets_are_refused(call):
    with pytest.raises(p.ProtocolError):
        call()


ids = st.integers(0, p.BROADCAST_ID)
params = st.binary(max_size=40)


@given(ids, st.sampled_from(sorted(p.INSTRUCTIONS)), params)
def test_instruction_round_trip(ident, inst, data):
    (packet,) = p.PacketParser().feed(p.instruction(ident, inst, data))
    assert (packet.ident, packet.code, packet.params) == (ident, inst, data)


@given(st.lists(st.tuples(ids, st.integers(0, 0x7F), params), max_size=5), st.binary(max_size=30),
       st.integers(1, 7))
def test_packets_survive_garbage_and_any_chunking(packets, garbage, chunk):
    stream = garbage.replace(b"\xff", b"\x00") + b"".join(p.status(i, e, d) for i, e, d in packets)
    parser = p.PacketParser()
    got = []
    for k in range(0, len(stream), chunk):
        got += parser.feed(stream[k:k + chunk])
    assert [(q.ident, q.code, q.params) for q in got] == packets


@settings(max_examples=300)
@given(st.binary(max_size=300), st.integers(1, 9))
def test_any_byte_stream_never_raises_and_yields_only_framed_checked_packets(stream, chunk):
    parser = p.PacketParser()
    packets = []
    for k in range(0, len(stream), chunk):
        packets += parser.feed(stream[k:k + chunk])
    for packet in packets:  # each one is in the stream, header to checksum
        body = bytes([packet.ident, len(packet.params) + 2, packet.code]) + packet.params
        assert p.HEADER + body + bytes([p.checksum(body)]) in stream
    assert len(parser.buffer) <= len(stream)


@given(ids, st.integers(0, 0x7F), st.binary(min_size=1, max_size=20), st.integers(0, 200), st.integers(1, 255))
def test_a_corrupted_reply_is_never_taken_for_the_original(ident, error, data, where, flip):
    good = p.status(ident, error, data)
    k = 2 + where % (len(good) - 2)  # anything after the header
    bad = good[:k] + bytes([good[k] ^ flip]) + good[k + 1:]
    packets = p.PacketParser().feed(bad)
    assert all((q.ident, q.code, q.params) != (ident, error, data) for q in packets)


def test_units():
    assert ct.signed_magnitude(1024 + 100) == -100 and ct.signed_magnitude(100) == 100
    assert ct.to_signed_magnitude(-100) == 1124 and ct.to_signed_magnitude(5000) == 1023
    assert ct.speed_rad_s(1023) == pytest.approx(1023 * 0.111 * 2 * math.pi / 60)
    assert ct.load_fraction(1024 + 1023) == pytest.approx(-1.0)
    assert ct.moving_speed_word(0.0) == 1  # 0 would mean full speed without control
    assert ct.moving_speed_word(1000.0) == 1023
    assert ct.moving_speed_word(1.0) == round(60 / (2 * math.pi) / 0.111)
