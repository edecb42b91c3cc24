"""VMC over OSC: a python-osc server on loopback gets one bundle per frame with every channel."""

import socket
import threading
import time

import numpy as np
import pytest
from pythonosc.dispatcher import Dispatcher
from pythonosc.osc_packet import OscPacket
from pythonosc.osc_server import BlockingOSCUDPServer

from animator.export import ExportError
from animator.export.channels import default_channel_map
from animator.export.vmc import DEFAULT_PORT, VmcStreamer, parse_osc_url, vmc_bundle


class Receiver:
    """A python-osc UDP server on 127.0.0.1 that groups messages into frames (T ... Apply)."""

    def __init__(self):
        self.frames, self.current, self.unexpected = [], None, []
        d = Dispatcher()
        d.map("/VMC/Ext/T", self._time)
        d.map("/VMC/Ext/Blend/Val", self._val)
        d.map("/VMC/Ext/Blend/Apply", self._apply)
        d.set_default_handler(lambda addr, *a: self.unexpected.append(addr))
        self.server = BlockingOSCUDPServer(("127.0.0.1", 0), d)
        self.server.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.port = self.server.server_address[1]
        self.thread = threading.Thread(target=self.server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
        self.thread.start()

    def _time(self, addr, t):
        self.current = {"t": t, "values": {}}

    def _val(self, addr, name, value):
        self.current["values"][name] = value

    def _apply(self, addr):
        self.frames.append(self.current)
        self.current = None

    def wait_for(self, n, timeout=10.0):
        end = time.monotonic() + timeout
        while len(self.frames) < n and time.monotonic() < end:
            time.sleep(0.01)
        return len(self.frames)

    def close(self):
        self.server.shutdown()
        self.server.server_close()


@pytest.fixture
def receiver():
    r = Receiver()
    yield r
    r.close()


def test_one_bundle_per_frame_with_every_channel_for_1000_frames(receiver):
    cmap = default_channel_map()
    rng = np.random.default_rng(5)
    acts = rng.uniform(0, 1, (1000, 6))
    with VmcStreamer(f"osc://127.0.0.1:{receiver.port}") as s:
        t0 = time.perf_counter()
        for k, b in enumerate(acts):
            assert s.send(b, t=k / 60)
            while time.perf_counter() < t0 + (k + 1) / 1000:  # 1 kHz pacing, gentle on a shared machine
                pass
        assert s.frames_sent == 1000 and s.frames_failed == 0 and s.error is None
    assert receiver.wait_for(1000) == 1000
    assert not receiver.unexpected
    expected = cmap.values(acts)
    for k, f in enumerate(receiver.frames):
        assert list(f["values"]) == list(cmap.names)  # every channel, in order, then Apply
        np.testing.assert_allclose([f["values"][n] for n in cmap.names], expected[k], atol=1e-6)  # OSC floats are 32-bit
        assert f["t"] == pytest.approx(k / 60, abs=1e-5)


def test_a_frame_is_one_bundle_datagram():
    dgram = vmc_bundle(["jawOpen", "eyeBlinkLeft"], [0.25, 1.0], t=1.5)
    packet = OscPacket(dgram)
    assert [m.message.address for m in packet.messages] == ["/VMC/Ext/T", "/VMC/Ext/Blend/Val", "/VMC/Ext/Blend/Val",
                                                             "/VMC/Ext/Blend/Apply"]
    assert packet.messages[1].message.params == ["jawOpen", 0.25]
    assert dgram.startswith(b"#bundle\x00")


@pytest.mark.parametrize("url, message", [
    ("127.0.0.1:39539", "expected osc://HOST:PORT"),
    ("", "expected osc://HOST:PORT"),
    ("udp://127.0.0.1:39539", "scheme must be osc://"),
    ("osc://:39539", "no host"),
    ("osc://127.0.0.1:port", "bad port"),
    ("osc://127.0.0.1:0", "outside 1..65535"),
    ("osc://127.0.0.1:99999", "bad port"),
    ("osc://127.0.0.1:/", "empty port"),
    ("osc://127.0.0.1:9000/VMC", "only osc://HOST:PORT"),
    ("osc://no-such-host.invalid:9000", "cannot resolve host"),
])
def test_bad_addresses_give_clear_errors(url, message):
    with pytest.raises(ExportError) as e:
        VmcStreamer(url)
    assert message in str(e.value) and repr(url) in str(e.value)


def test_address_parsing():
    assert parse_osc_url("osc://127.0.0.1") == ("127.0.0.1", DEFAULT_PORT)
    assert parse_osc_url("OSC://localhost:9000") == ("localhost", 9000)
    assert parse_osc_url("osc://[::1]:39540") == ("::1", 39540)


def test_nothing_listening_gives_a_message_and_the_caller_goes_on():
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()  # a port nobody listens on
    messages = []
    s = VmcStreamer(f"osc://127.0.0.1:{port}", on_error=messages.append)
    results = [s.send(np.full(6, 0.5)) for _ in range(20)]  # never raises
    assert not all(results) and s.frames_failed >= 1
    assert len(messages) == 1 and "nothing is listening" in messages[0] and str(port) in messages[0]
    assert "failed" in s.status() and "nothing is listening" in s.status()
    s.close()
    assert s.send(np.zeros(6)) is False and "closed" in s.error
