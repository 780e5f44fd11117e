"""Drives the real server with the client generated, unedited, from openapi/openapi.json:
create a recording, upload two frames, seal it, read it back."""

import struct
import sys
import zlib

from hedpf_client import Client
from hedpf_client.api.recordings import create, get, put_frame, seal
from hedpf_client.models import CreateRecording, Frame, Recording
from hedpf_client.types import File


def gray_png(width: int, height: int, shade: int) -> bytes:
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    rows = b"".join(b"\x00" + bytes((shade + x + y) % 256 for x in range(width)) for y in range(height))
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0))
        + chunk(b"IDAT", zlib.compress(rows))
        + chunk(b"IEND", b"")
    )


def main(base_url: str) -> None:
    client = Client(base_url=base_url, raise_on_unexpected_status=True)
    created = create.sync(client=client, body=CreateRecording(name="generated client", fps=150.0))
    assert isinstance(created, Recording), created
    assert created.state.value == "open"
    for index in range(2):
        png = gray_png(32, 8, index * 40)
        stored = put_frame.sync(id=created.id, index=index, client=client, body=File(payload=png, file_name=f"{index}.png"))
        assert isinstance(stored, Frame), stored
        assert (stored.width, stored.height, stored.channels) == (32, 8, 1)
    sealed = seal.sync(id=created.id, client=client)
    assert isinstance(sealed, Recording) and sealed.state.value == "sealed", sealed
    fetched = get.sync(id=created.id, client=client)
    assert isinstance(fetched, Recording), fetched
    assert fetched.frame_count == 2 and fetched.width == 32 and fetched.height == 8, fetched
    print(f"generated client: created, uploaded, sealed and read back recording {fetched.id}")


if __name__ == "__main__":
    main(sys.argv[1])
