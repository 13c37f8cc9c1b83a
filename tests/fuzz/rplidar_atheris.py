"""Coverage-guided fuzzing of the RPLIDAR decoders with atheris (not collected by pytest).

    python tests/fuzz/rplidar_atheris.py -atheris_runs=200000

One input drives all three decoders: its first byte picks the stream the host `Decoder` opens
first (none, nodes, express, ultra) and the cut points; the rest is fed in pieces to `Decoder`
(its `Nodes` on to a `ScanAssembler`) and to the device-role `RequestDecoder`. After every
feed the bytes (nodes) must balance, buffers stay bounded and scan times never go backwards;
any exception is a finding.
"""

from __future__ import annotations

import sys
from pathlib import Path

import atheris
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

with atheris.instrument_imports():
    from dcl_hil.drivers.rplidar import protocol as P

OPENINGS = (b"", *(P.encode_stream_descriptor(k) for k in (0x81, 0x82, 0x84)))


def one_input(data: bytes) -> None:
    if len(data) < 2:
        return
    head, body = data[0], data[1:]
    dec, asm, req = P.Decoder(), P.ScanAssembler(min_points=1), P.RequestDecoder()
    dec.feed(OPENINGS[head & 3], 0.0)
    step = 1 + (head >> 2) * 7  # piece size 1..442
    for i in range(0, len(body), step):
        piece = body[i : i + step]
        for ev in dec.feed(piece, 0.01 * i):
            if isinstance(ev, P.Nodes):
                for scan in asm.push(ev):
                    assert np.all(np.diff(scan.t) >= 0), "scan times went backwards"
        assert dec.bytes_fed == dec.bytes_decoded + dec.rejected_total + dec.buffered
        assert dec.peak_buffered <= 65536
        pushed = asm.nodes_published + asm.buffered + sum(asm.dropped.values())
        assert asm.nodes_pushed == pushed
        req.feed(piece, 0.01 * i)
        assert req.bytes_fed == req.bytes_decoded + sum(req.rejected.values()) + req.buffered


def main() -> None:
    atheris.Setup(sys.argv, one_input)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
