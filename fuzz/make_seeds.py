"""Writes the fuzz targets' seed corpus (fuzz/seeds/<target>/) from the committed fixtures
and a few hand-made inputs: `python3 fuzz/make_seeds.py`. Standard library only."""

import io
import json
import pathlib
import struct
import tarfile
import zlib

ROOT = pathlib.Path(__file__).resolve().parent.parent
SEEDS = ROOT / "fuzz" / "seeds"
FIXTURES = ROOT / "tests" / "fixtures"


def png(width, height, seed=0, depth=8):
    """A gray PNG, written by hand (filter 0 on every row)."""
    rows = b""
    for y in range(height):
        row = bytes((x * 7 + y * 3 + seed) & 0xFF for x in range(width * depth // 8))
        rows += b"\0" + row
    def chunk(kind, data):
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))
    ihdr = struct.pack(">IIBBBBB", width, height, depth, 0, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(rows))
            + chunk(b"IEND", b""))


def tar_of(entries):
    out = io.BytesIO()
    with tarfile.open(fileobj=out, mode="w", format=tarfile.GNU_FORMAT) as tar:
        for name, data in entries:
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
    return out.getvalue()


def multipart(parts):
    body = b""
    for field, filename, data in parts:
        body += b"--XyZ\r\n"
        body += f'Content-Disposition: form-data; name="{field}"; filename="{filename}"\r\n'.encode()
        body += b"Content-Type: application/octet-stream\r\n\r\n" + data + b"\r\n"
    return body + b"--XyZ--\r\n"


def photron_pair(frames=2, width=8, height=4, depth=8):
    """A .cihx-style header for a small recording, with its .mraw."""
    header = (
        "<cih><frameInfo><recordRate>1000</recordRate><totalFrame>{n}</totalFrame>"
        "<startFrame>0</startFrame></frameInfo><imageDataInfo><resolution><width>{w}</width>"
        "<height>{h}</height></resolution><colorInfo><bit>{d}</bit><type>Mono</type>"
        "</colorInfo><effectiveBit><depth>{d}</depth><side>Lower</side></effectiveBit>"
        "</imageDataInfo><saveStep>1</saveStep><fileFormat>MRaw</fileFormat></cih>"
    ).format(n=frames, w=width, h=height, d=depth).encode()
    mraw = bytes((i * 13) & 0xFF for i in range(frames * width * height * depth // 8))
    return header, mraw


def small_cine(images=2):
    """The Phantom fixture cut to its first `images` images, offsets rewritten."""
    data = (FIXTURES / "phantom" / "data_small_cine.cine").read_bytes()
    version = struct.unpack_from("<H", data, 6)[0]
    off_header, off_setup, off_offsets = struct.unpack_from("<III", data, 24)
    size_image = struct.unpack_from("<I", data, off_header + 20)[0]
    width = 8 if version else 4
    fmt = "<Q" if version else "<I"
    head = bytearray(data[:off_offsets])
    struct.pack_into("<I", head, 12, images)
    struct.pack_into("<I", head, 20, images)
    blobs, offsets, at = [], [], off_offsets + images * width
    for i in range(images):
        start = struct.unpack_from(fmt, data, off_offsets + i * width)[0]
        annotation = struct.unpack_from("<I", data, start)[0]
        blob = data[start:start + annotation + size_image]
        offsets.append(at)
        blobs.append(blob)
        at += len(blob)
    table = b"".join(struct.pack(fmt, o) for o in offsets)
    return bytes(head) + table + b"".join(blobs)


def job_specs():
    roi = {"name": "top", "x": 10, "y": 20, "width": 16, "height": 15}
    yield {"recording_id": "r", "rois": [roi]}
    yield {"recording_id": "r", "rois": [roi, dict(roi, name="b", x=40)], "method": "pme",
           "bands": [{"low_hz": 5, "high_hz": 7, "alpha": 10}], "particles": 2000, "seed": 3,
           "max_modes": 4, "ods": "imag", "filter": {"sigma_rgb": 0.1}}
    yield {"recording_id": "r", "rois": [roi], "method": "template",
           "reference": {"series": [{"roi": "top", "dy": [0.0, 0.1, 0.2]}]}}
    yield {"recording_id": "r", "rois": [roi], "reference": {"cantilever": {
        "length_m": 0.5, "width_m": 0.03, "thickness_m": 0.003, "youngs_modulus_pa": 2.0e11,
        "density_kg_m3": 7850, "positions_m": [0.1]}}}


def write(target, name, data):
    folder = SEEDS / target
    folder.mkdir(parents=True, exist_ok=True)
    (folder / name).write_bytes(data)


def main():
    frames = [png(12, 6, i) for i in range(3)]
    write("tar", "three_frames", tar_of([(f"take/{i:03}.png", f) for i, f in enumerate(frames)]))
    write("tar", "one_bad", tar_of([("a.png", frames[0]), ("b.png", b"not an image")]))
    write("tar", "sixteen_bit", tar_of([("a.png", png(4, 4, 0, 16))]))
    header, mraw = photron_pair()
    write("multipart", "frames", multipart([("f", f"{i}.png", f) for i, f in enumerate(frames)]))
    write("multipart", "photron", multipart([("h", "take.cihx", header), ("m", "take.mraw", mraw)]))
    write("multipart", "cine", multipart([("cine", "take.cine", small_cine(1))]))
    cih = (FIXTURES / "photron" / "data_showcase.cih").read_bytes()
    for name, (h, m) in {
        "cihx_8bit": (header, mraw),
        "cihx_12bit": photron_pair(2, 8, 4, 12),
        "cihx_16bit": photron_pair(1, 4, 4, 16),
        "cih_fixture_header": (cih, b"\0" * 64),
    }.items():
        write("photron", name, struct.pack("<H", len(h)) + h + m)
    write("cine", "two_images", small_cine(2))
    for i, spec in enumerate(job_specs()):
        write("job_spec", f"spec{i}", json.dumps(spec).encode())


if __name__ == "__main__":
    main()
