"""The binary blob of the integer network (what the C core loads) and the C header that embeds it.

Format version 1, little-endian, every section aligned to 8 bytes:

    header (64 B)
      0  char[4]  magic "CFKN"
      4  u16      format version (1)
      6  u16      header size (64)
      8  u32      payload size (bytes after the header)
     12  u32      CRC-32 (IEEE, as zlib.crc32) of bytes 16 .. end: the rest of the header and the payload
     16  u16 x 5  input height, input width, output height, output width, output channels
     26  u16      layer count
     28  u8       logit fraction bits
     29  u8       stride (input pixels per output cell)
     30  u8       variant (0 reference, 1 paper, 255 other)
     31  u8[33]   zero
    payload
      layer table, 32 B per layer:
      0  u8   kind (1 conv, 2 max-pool)      1 u8 kernel   2 u8 stride   3 u8 pad
      4  u8   flags (bit 0: int32 output)    5 u8 shift d  6 u16 zero
      8  u16  in channels   10 u16 out channels
     12  u16  in height     14 u16 in width   16 u16 out height   18 u16 out width
     20  u32  weights offset  24 u32 k offset  28 u32 lambda offset   (from the payload start; 0 for pooling)
      then per conv layer: int8 weights [out][ky][kx][in], int32 k[out], int64 lambda[out]
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np

from cfkit.deploy.intmodel import (
    MAX_ABS_LAMBDA,
    MAX_REDUCTION,
    MAX_SHIFT,
    IntegerModel,
    IntLayer,
    output_size,
)
from cfkit.errors import ConfigError, InputError

BLOB_FILE = "model_int8.bin"  # the name `cfkit export` gives it
MAGIC = b"CFKN"
FORMAT_VERSION = 1
HEADER_SIZE = 64
LAYER_ENTRY_SIZE = 32
KIND_CONV, KIND_MAXPOOL = 1, 2
FLAG_INT32_OUT = 1
VARIANT_CODES = {"reference": 0, "paper": 1}
_HEADER = struct.Struct("<4sHHII5HHBBB")
_LAYER = struct.Struct("<BBBBBBHHHHHHHIII")
# The C core's fixed buffers (firmware_app/gap8/core/cfk_net.h); a blob beyond them is refused on both sides.
MAX_LAYERS = 16
MAX_TOTAL_CHANNELS = 320
MAX_KERNEL = 16
MAX_SIDE = 2048


class BlobError(ValueError):
    """The bytes are not a valid blob; the message says why."""


def _align8(n: int) -> int:
    return (n + 7) & ~7


def write_blob(model: IntegerModel) -> bytes:
    """Serialize an integer network (see the module docstring)."""
    check_model(model)
    layers = model.layers
    table_size = LAYER_ENTRY_SIZE * len(layers)
    data = bytearray()
    offset = _align8(table_size)
    entries = []
    for layer in layers:
        if layer.kind == "maxpool":
            entries.append((KIND_MAXPOOL, 0, 0, 0))
            continue
        weights_at = offset + len(data)
        data += layer.weights.astype(np.int8).tobytes()
        data += bytes(_align8(len(data)) - len(data))
        k_at = offset + len(data)
        data += layer.k.astype("<i4").tobytes()
        data += bytes(_align8(len(data)) - len(data))
        lam_at = offset + len(data)
        data += layer.lam.astype("<i8").tobytes()
        entries.append((KIND_CONV, weights_at, k_at, lam_at))
    table = bytearray()
    for layer, (kind, weights_at, k_at, lam_at) in zip(layers, entries, strict=True):
        table += _LAYER.pack(kind, layer.kernel, layer.stride, layer.pad, FLAG_INT32_OUT if layer.out_int32 else 0,
                             layer.shift, 0, layer.in_channels, layer.out_channels, *layer.in_size,
                             *layer.out_size, weights_at, k_at, lam_at)
    payload = bytes(table) + bytes(offset - table_size) + bytes(data)
    header_tail = struct.pack("<5HHBBB", *model.in_size, *model.out_size, model.out_channels, len(layers),
                              model.logit_frac_bits, model.stride, VARIANT_CODES.get(model.variant, 255))
    header_tail += bytes(HEADER_SIZE - 16 - len(header_tail))
    crc = zlib.crc32(header_tail + payload)
    head = MAGIC + struct.pack("<HHII", FORMAT_VERSION, HEADER_SIZE, len(payload), crc)
    return head + header_tail + payload


def check_model(model: IntegerModel) -> None:
    """Raises BlobError if the network breaks a rule of the format or a bound of the C core."""
    layers = model.layers
    if not layers or len(layers) > MAX_LAYERS:
        raise BlobError(f"{len(layers)} layers (1 to {MAX_LAYERS} allowed)")
    if sum(layer.out_channels for layer in layers if layer.kind == "conv") > MAX_TOTAL_CHANNELS:
        raise BlobError(f"more than {MAX_TOTAL_CHANNELS} output channels in all")
    if model.logit_frac_bits < 4 or model.logit_frac_bits > 24:
        raise BlobError(f"logit fraction bits {model.logit_frac_bits} outside 4..24")
    previous = None
    for index, layer in enumerate(layers):
        where = f"layer {index}"
        if previous is not None and (layer.in_size != previous.out_size
                                     or layer.in_channels != previous.out_channels):
            raise BlobError(f"{where}: input does not match the previous layer's output")
        expected = tuple(output_size(s, layer.kernel, layer.stride, layer.pad) for s in layer.in_size)
        if layer.out_size != expected or min(expected) < 1 or layer.kernel < 1 or layer.stride < 1:
            raise BlobError(f"{where}: output size {layer.out_size} does not follow from its input and kernel")
        if layer.kernel > MAX_KERNEL:
            raise BlobError(f"{where}: kernel {layer.kernel} above {MAX_KERNEL}")
        if max(layer.in_size) > MAX_SIDE:
            raise BlobError(f"{where}: input {layer.in_size} larger than {MAX_SIDE} px")
        if layer.pad >= layer.kernel:
            raise BlobError(f"{where}: padding {layer.pad} not below the kernel size {layer.kernel}")
        if (index == len(layers) - 1) != layer.out_int32 or (layer.kind == "maxpool" and layer.out_int32):
            raise BlobError(f"{where}: only the last layer, a convolution, has int32 output")
        if layer.kind == "maxpool":
            if layer.in_channels != layer.out_channels or layer.pad:
                raise BlobError(f"{where}: pooling keeps its channels and has no padding")
            previous = layer
            continue
        if layer.kind != "conv":
            raise BlobError(f"{where}: unknown kind {layer.kind!r}")
        if layer.kernel * layer.kernel * layer.in_channels > MAX_REDUCTION:
            raise BlobError(f"{where}: reduction over {layer.kernel}x{layer.kernel}x{layer.in_channels} "
                            f"exceeds {MAX_REDUCTION} terms")
        if not 0 <= layer.shift <= MAX_SHIFT:
            raise BlobError(f"{where}: shift {layer.shift} outside 0..{MAX_SHIFT}")
        if np.abs(layer.lam.astype(np.int64)).max() > MAX_ABS_LAMBDA:
            raise BlobError(f"{where}: a requantization offset exceeds 2^60")
        if layer.weights.shape != (layer.out_channels, layer.kernel, layer.kernel, layer.in_channels):
            raise BlobError(f"{where}: weights of shape {layer.weights.shape}")
        previous = layer
    if model.out_channels != 2:
        raise BlobError(f"{model.out_channels} output maps; the decoder needs 2 (position, LED)")
    if model.in_size[0] % model.out_size[0] or model.in_size[0] // model.out_size[0] != \
            model.in_size[1] // model.out_size[1]:
        raise BlobError("the output grid is not the input divided by one integer stride")


def read_blob(blob: bytes) -> IntegerModel:
    """Parse and check a blob; raises BlobError naming the first problem (CRC, version, layout)."""
    if len(blob) < HEADER_SIZE:
        raise BlobError(f"{len(blob)} bytes, shorter than the {HEADER_SIZE}-byte header")
    magic, version, header_size, payload_size, crc, in_h, in_w, out_h, out_w, out_c, count, frac, stride, code = \
        _HEADER.unpack_from(blob)
    if magic != MAGIC:
        raise BlobError(f"not a cfkit network blob (magic {magic!r})")
    if version != FORMAT_VERSION:
        raise BlobError(f"format version {version}, this cfkit reads version {FORMAT_VERSION}")
    if header_size != HEADER_SIZE or len(blob) != HEADER_SIZE + payload_size:
        raise BlobError(f"{len(blob)} bytes, the header announces {header_size} + {payload_size}")
    if zlib.crc32(blob[16:]) != crc:
        raise BlobError("CRC-32 mismatch: the blob is corrupt")
    payload = blob[HEADER_SIZE:]
    if count < 1 or count > MAX_LAYERS or count * LAYER_ENTRY_SIZE > payload_size:
        raise BlobError(f"layer count {count}")
    layers = []
    for i in range(count):
        (kind, kernel, lstride, pad, flags, shift, _, cin, cout, ih, iw, oh, ow, w_at, k_at, lam_at) = \
            _LAYER.unpack_from(payload, i * LAYER_ENTRY_SIZE)
        if kind == KIND_MAXPOOL:
            layers.append(IntLayer("maxpool", kernel, lstride, pad, cin, cout, (ih, iw), (oh, ow)))
            continue
        if kind != KIND_CONV:
            raise BlobError(f"layer {i}: unknown kind {kind}")
        n_weights = cout * kernel * kernel * cin
        for at, size in ((w_at, n_weights), (k_at, 4 * cout), (lam_at, 8 * cout)):
            if at % 8 or at + size > payload_size:
                raise BlobError(f"layer {i}: a section lies outside the payload or is misaligned")
        weights = np.frombuffer(payload, np.int8, n_weights, w_at).reshape(cout, kernel, kernel, cin)
        k = np.frombuffer(payload, "<i4", cout, k_at).astype(np.int32)
        lam = np.frombuffer(payload, "<i8", cout, lam_at).astype(np.int64)
        layers.append(IntLayer("conv", kernel, lstride, pad, cin, cout, (ih, iw), (oh, ow), weights.copy(), k, lam,
                               shift, bool(flags & FLAG_INT32_OUT)))
    names = {v: k for k, v in VARIANT_CODES.items()}
    model = IntegerModel(names.get(code, "other"), tuple(layers), frac)
    check_model(model)
    if (model.in_size, model.out_size, model.out_channels, model.stride) != ((in_h, in_w), (out_h, out_w), out_c,
                                                                             stride):
        raise BlobError("the header's sizes disagree with the layer table")
    return model


def load_blob(path: str | Path) -> IntegerModel:
    """Read a blob file; raises InputError (one line) if it is missing or invalid."""
    path = Path(path)
    try:
        return read_blob(path.read_bytes())
    except OSError as exc:
        raise InputError(path, f"cannot read ({exc.strerror or exc})") from exc
    except BlobError as exc:
        raise InputError(path, str(exc)) from exc


def c_header(blob: bytes, model: IntegerModel, band_rows: int, arena_bytes: int) -> str:
    """A C header embedding the blob as `cfk_model_blob`, with its sizes as macros.

    Args:
        blob: the blob bytes.
        model: the network it holds.
        band_rows: the band height the memory plan used.
        arena_bytes: the arena the C core needs at that band height (`cfk_session_required_bytes`).
    """
    crc = struct.unpack_from("<I", blob, 12)[0]
    lines = [
        "/* Generated by `cfkit export`: the integer network as the C core loads it. Do not edit. */",
        "#ifndef CFK_MODEL_INT8_H",
        "#define CFK_MODEL_INT8_H",
        "",
        "#include <stdint.h>",
        "",
        f"#define CFK_MODEL_FORMAT_VERSION {FORMAT_VERSION}u",
        f"#define CFK_MODEL_CRC32 0x{crc:08X}u",
        f"#define CFK_MODEL_VARIANT \"{model.variant}\"",
        f"#define CFK_MODEL_IN_HEIGHT {model.in_size[0]}u",
        f"#define CFK_MODEL_IN_WIDTH {model.in_size[1]}u",
        f"#define CFK_MODEL_OUT_HEIGHT {model.out_size[0]}u",
        f"#define CFK_MODEL_OUT_WIDTH {model.out_size[1]}u",
        f"#define CFK_MODEL_OUT_CHANNELS {model.out_channels}u",
        f"#define CFK_MODEL_BAND_ROWS {band_rows}u",
        f"#define CFK_MODEL_ARENA_BYTES {arena_bytes}u",
        f"#define CFK_MODEL_BLOB_SIZE {len(blob)}u",
        "",
        "static const uint8_t cfk_model_blob[CFK_MODEL_BLOB_SIZE] = {",
    ]
    for start in range(0, len(blob), 16):
        lines.append("    " + ", ".join(f"0x{b:02X}" for b in blob[start:start + 16]) + ",")
    lines += ["};", "", "#endif /* CFK_MODEL_INT8_H */", ""]
    return "\n".join(lines)


def find_blob(run_dir: str | Path | None, blob: str | Path | None, option: str = "--blob") -> Path:
    """The int8 blob to use: `blob` (a file, or a `cfkit export` directory), else `RUN/model_int8.bin`;
    `option` names the command-line option in the messages.

    Raises:
        ConfigError: none found (the message says how to make one).
    """
    if blob is not None:
        path = Path(blob)
        path = path / BLOB_FILE if path.is_dir() else path
        if not path.is_file():
            raise ConfigError(f"{option} {blob}: no such file (expected {BLOB_FILE} written by cfkit export)")
        return path
    if run_dir is not None and (Path(run_dir) / BLOB_FILE).is_file():
        return Path(run_dir) / BLOB_FILE
    raise ConfigError(f"--int8 needs the integer network: run `cfkit export {run_dir or 'RUN'} --out DIR` and "
                      f"pass --blob DIR (or put {BLOB_FILE} into the run directory)")
