"""Live streaming over the VMC protocol (OSC over UDP), as VSeeFace, Warudo and VMagicMirror receive it.

Per frame, one OSC bundle (encoded with ``python-osc``)::

    /VMC/Ext/T           <float time>            (seconds since the stream started)
    /VMC/Ext/Blend/Val   <string name> <float value>   for every channel
    /VMC/Ext/Blend/Apply

The channels come from a :class:`~animator.export.channels.ChannelMap` (default: the ARKit
names, lowerCamelCase; a mapping file renames them for a model whose clips are named otherwise).
VMC receivers listen on UDP port 39539 by default.

Addresses are ``osc://HOST:PORT`` (``osc://HOST`` means port 39539; IPv6 as ``osc://[::1]:39539``).
A malformed address or a host that does not resolve raises
:class:`~animator.export.errors.ExportError` when the streamer is made. After that, sending never
raises for network trouble: UDP does not know whether anyone listens, but the socket is
connected, so an ICMP "port unreachable" from the receiver's machine arrives as ``ECONNREFUSED``
on a later send. :meth:`VmcStreamer.send` then returns False, counts the frame in
``frames_failed``, keeps the message in :attr:`VmcStreamer.error` (until sends have gone through
for :data:`ERROR_HOLD_S`) and calls ``on_error`` once per distinct problem, so the caller (the
live dock, the CLI) can say so and go on. Sending resumes by itself when the receiver starts.
"""

from __future__ import annotations

import errno
import socket
import time
from urllib.parse import urlsplit

import numpy as np
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message_builder import OscMessageBuilder

from animator.export.channels import default_channel_map
from animator.export.errors import ExportError

DEFAULT_PORT = 39539
SCHEME = "osc"
BLEND_VAL = "/VMC/Ext/Blend/Val"
BLEND_APPLY = "/VMC/Ext/Blend/Apply"
TIME = "/VMC/Ext/T"
#: a problem stays in :attr:`VmcStreamer.error` until sends have gone through for this long (with
#: nobody listening, every other UDP send "succeeds": the refusal arrives on the next one)
ERROR_HOLD_S = 1.0


def parse_osc_url(url):
    """``(host, port)`` of an ``osc://HOST[:PORT]`` address.

    Examples
    --------
    >>> parse_osc_url("osc://127.0.0.1:39540")
    ('127.0.0.1', 39540)
    >>> parse_osc_url("osc://localhost")
    ('localhost', 39539)
    >>> parse_osc_url("osc://[::1]:9000")
    ('::1', 9000)

    Raises
    ------
    ExportError
        Not ``osc://``, no host, a port that is not a number in 1..65535, or a path or query.
    """
    if not isinstance(url, str) or not url.strip():
        raise ExportError(f"stream address {url!r}: expected osc://HOST:PORT (e.g. osc://127.0.0.1:{DEFAULT_PORT})")
    u = url.strip()
    if "://" not in u:
        raise ExportError(f"stream address {url!r}: expected osc://HOST:PORT (e.g. osc://127.0.0.1:{DEFAULT_PORT})")
    try:
        parts = urlsplit(u)
        port = parts.port
    except ValueError as e:
        raise ExportError(f"stream address {url!r}: bad port ({e}); expected osc://HOST:PORT with PORT in 1..65535") from None
    if parts.scheme.lower() != SCHEME:
        raise ExportError(f"stream address {url!r}: the scheme must be osc:// (VMC over OSC/UDP), got {parts.scheme}://")
    if not parts.hostname:
        raise ExportError(f"stream address {url!r}: no host; expected osc://HOST:PORT")
    if parts.path not in ("", "/") or parts.query or parts.fragment or parts.username or parts.password:
        raise ExportError(f"stream address {url!r}: only osc://HOST:PORT is understood (no path, query or user)")
    if port is None:
        if parts.netloc.endswith(":"):
            raise ExportError(f"stream address {url!r}: empty port; expected osc://HOST:PORT")
        port = DEFAULT_PORT
    if not 1 <= port <= 65535:
        raise ExportError(f"stream address {url!r}: port {port} is outside 1..65535")
    return parts.hostname, port


def vmc_bundle(names, values, t=None):
    """The datagram of one frame's bundle (see the module docstring).

    Parameters
    ----------
    names : sequence of str
    values : sequence of float
    t : float, optional
        Adds ``/VMC/Ext/T`` first.

    Returns
    -------
    bytes
    """
    bb = OscBundleBuilder(IMMEDIATELY)
    if t is not None:
        m = OscMessageBuilder(TIME)
        m.add_arg(float(t), OscMessageBuilder.ARG_TYPE_FLOAT)
        bb.add_content(m.build())
    for n, v in zip(names, values):
        m = OscMessageBuilder(BLEND_VAL)
        m.add_arg(n, OscMessageBuilder.ARG_TYPE_STRING)
        m.add_arg(float(v), OscMessageBuilder.ARG_TYPE_FLOAT)
        bb.add_content(m.build())
    bb.add_content(OscMessageBuilder(BLEND_APPLY).build())
    return bb.build().dgram


class VmcStreamer:
    """Sends one VMC bundle per frame to ``osc://HOST:PORT``.

    Parameters
    ----------
    url : str
        ``osc://HOST[:PORT]``.
    channel_map : ChannelMap, optional
    send_time : bool
        Include ``/VMC/Ext/T`` (seconds since the first frame).
    on_error : callable, optional
        ``on_error(message)``, called once for each new problem (e.g. nothing listening).

    Attributes
    ----------
    frames_sent, frames_failed : int
    error : str or None
        The last problem, None while frames go through.

    Raises
    ------
    ExportError
        Bad address, or the host does not resolve.
    """

    def __init__(self, url, channel_map=None, send_time=True, on_error=None):
        self.url = url
        self.host, self.port = parse_osc_url(url)
        self.channel_map = channel_map or default_channel_map()
        self.names = list(self.channel_map.names)
        self.send_time = send_time
        self.on_error = on_error
        self.frames_sent = self.frames_failed = 0
        self.error = None
        self._error_time = 0.0
        self._t0 = None
        try:
            infos = socket.getaddrinfo(self.host, self.port, type=socket.SOCK_DGRAM)
        except socket.gaierror as e:
            raise ExportError(f"stream address {url!r}: cannot resolve host {self.host!r} ({e.strerror})") from None
        last = None
        self.sock = None
        for family, kind, proto, _, addr in infos:
            try:
                s = socket.socket(family, kind, proto)
            except OSError as e:
                last = e
                continue
            try:
                s.connect(addr)  # connected: ICMP "port unreachable" comes back as ECONNREFUSED
            except OSError as e:
                s.close()
                last = e
                continue
            self.sock = s
            break
        if self.sock is None:
            raise ExportError(f"stream address {url!r}: cannot open a UDP socket to it ({getattr(last, 'strerror', last)})")
        self.sock.settimeout(0.05)

    def _fail(self, message):
        self.frames_failed += 1
        self._error_time = time.monotonic()
        if message != self.error:
            self.error = message
            if self.on_error is not None:
                self.on_error(message)
        return False

    def send_values(self, values, t=None):
        """Send one frame of channel values (``len(channel_map)`` floats); returns whether it went out."""
        if self.sock is None:
            return self._fail(f"{self.url}: the stream is closed")
        now = time.perf_counter() if t is None else float(t)
        if self._t0 is None:
            self._t0 = now
        data = vmc_bundle(self.names, values, (now - self._t0) if self.send_time else None)
        try:
            self.sock.send(data)
        except ConnectionRefusedError:
            return self._fail(f"{self.url}: nothing is listening there (connection refused); start the VMC receiver "
                              f"(VSeeFace, Warudo...) on port {self.port} - the stream keeps trying")
        except (BlockingIOError, TimeoutError, socket.timeout):
            return self._fail(f"{self.url}: the network is not keeping up; frames are being dropped")
        except OSError as e:
            if e.errno in (errno.ENETUNREACH, errno.EHOSTUNREACH, errno.EHOSTDOWN, errno.ENETDOWN):
                return self._fail(f"{self.url}: host unreachable ({e.strerror})")
            if e.errno == errno.EMSGSIZE:
                return self._fail(f"{self.url}: a frame is too large for one UDP datagram ({len(data)} bytes)")
            return self._fail(f"{self.url}: cannot send ({e.strerror or e})")
        self.frames_sent += 1
        if self.error is not None and time.monotonic() - self._error_time > ERROR_HOLD_S:
            self.error = None  # no complaint for a while: the receiver is back
        return True

    def send(self, actions, t=None):
        """Send one frame of action weights ``(6,)`` (None or NaN: the neutral face); returns whether it went out."""
        b = np.zeros(6) if actions is None else np.asarray(actions, dtype=np.float64)
        return self.send_values(self.channel_map.values(b).tolist(), t)

    def close(self):
        """Close the socket (further sends fail softly)."""
        if self.sock is not None:
            self.sock.close()
            self.sock = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def status(self):
        """One line for a readout: frames sent / failed and the last problem."""
        s = f"VMC {self.url}: {self.frames_sent} sent"
        if self.frames_failed:
            s += f", {self.frames_failed} failed"
        return s + (f" - {self.error}" if self.error else "")
