"""The acoustic model's files: where they are, reading them in NumPy, and a model directory
with changed front-end settings.

Why an overlay directory: pocketsphinx 5 reads the model's feat.params *after* the
Decoder's keyword arguments, so `Decoder(remove_noise=False)` (or lowerf, nfilt, ...) is
silently ignored (checked: `Decoder(remove_noise=False).config["remove_noise"]` is True).
The only way to change a front-end setting is a model directory whose feat.params says so;
model_dir_with() makes one from symlinks to the bundled files.

Formats (sphinx binary): means/variances are "s3" files (text header up to "endhdr\n", a
byte-order word 0x11223344, then n_codebook, n_stream, n_density, the stream lengths, the
float count and the floats); sendump holds the mixture weights of every senone as bytes,
negated log weights in units of 2**10 of log base 1.0001 (ptm_mgau.c, SENSCR_SHIFT); mdef
names the context-independent phones, whose order is the codebook order of a PTM model.
"""
from __future__ import annotations

import hashlib
import math
import os
import tempfile
from dataclasses import dataclass

import numpy as np

_S3_MAGIC = 0x11223344
LOG_BASE = 1.0001          # pocketsphinx's logmath base
SENSCR_SHIFT = 10          # sendump weights are stored >> this


def default_model_dir() -> str:
    from pocketsphinx import get_model_path
    return os.path.join(get_model_path(), "en-us", "en-us")


def read_s3_gaussians(path: str) -> np.ndarray:
    """means or variances -> float32 (n_codebook, n_stream, n_density, stream_len); all
    streams must have the same length (they do in the 1s_c_d_dd PTM model: 3 x 13)."""
    data = open(path, "rb").read()
    end = data.index(b"endhdr\n") + len(b"endhdr\n")
    order = "<" if int.from_bytes(data[end:end + 4], "little") == _S3_MAGIC else ">"
    head = np.frombuffer(data, order + "i4", count=3, offset=end + 4)
    n_cb, n_feat, n_dens = (int(v) for v in head)
    lens = np.frombuffer(data, order + "i4", count=n_feat, offset=end + 16)
    if len(set(lens.tolist())) != 1:
        raise ValueError(f"{path}: unequal stream lengths {lens.tolist()}")
    off = end + 16 + 4 * n_feat
    n = int(np.frombuffer(data, order + "i4", count=1, offset=off)[0])
    if n != n_cb * n_feat * n_dens * int(lens[0]):
        raise ValueError(f"{path}: {n} floats for {n_cb}x{n_feat}x{n_dens}x{lens[0]}")
    vals = np.frombuffer(data, order + "f4", count=n, offset=off + 4)
    return vals.reshape(n_cb, n_feat, n_dens, int(lens[0])).astype(np.float32)


def write_s3_gaussians(path: str, arr: np.ndarray) -> None:
    """The inverse of read_s3_gaussians (little-endian, no checksum)."""
    n_cb, n_feat, n_dens, veclen = arr.shape
    with open(path, "wb") as f:
        f.write(b"s3\nversion 1.0\nchksum0 no\nendhdr\n")
        f.write(np.array([_S3_MAGIC, n_cb, n_feat, n_dens] + [veclen] * n_feat + [arr.size], "<u4").tobytes())
        f.write(np.ascontiguousarray(arr, dtype="<f4").tobytes())


def read_sendump_logw(path: str) -> np.ndarray:
    """sendump -> natural-log mixture weights, float32 (n_stream, n_density, n_senone)."""
    data = open(path, "rb").read()
    pos, n_feat = 0, None
    while True:                    # the header: length-prefixed strings, a zero length ends it
        n = int.from_bytes(data[pos:pos + 4], "little")
        pos += 4
        if n == 0:
            break
        text = data[pos:pos + n - 1].decode("ascii", "replace")
        if text.startswith("feature_count"):
            n_feat = int(text.split()[1])
        if text.startswith("cluster_count") and int(text.split()[1]) != 0:
            raise ValueError(f"{path}: clustered sendump not supported")
        pos += n
    n_cw, n_sen = (int(v) for v in np.frombuffer(data, "<i4", count=2, offset=pos))
    pos += 8
    n_feat = n_feat or 1
    q = np.frombuffer(data, np.uint8, count=n_feat * n_cw * n_sen, offset=pos).reshape(n_feat, n_cw, n_sen)
    return (-(q.astype(np.float32)) * (2 ** SENSCR_SHIFT) * math.log(LOG_BASE)).astype(np.float32)


def read_ciphones(mdef_path: str) -> list[str]:
    """The context-independent phone names of a binary mdef, in id order."""
    data = open(mdef_path, "rb").read()
    if data[:4] != b"BMDF":
        raise ValueError(f"{mdef_path}: not a binary mdef")
    pos = 12 + int.from_bytes(data[8:12], "little")
    n_ci = int.from_bytes(data[pos:pos + 4], "little")
    pos += 40
    names = []
    for _ in range(n_ci):
        end = data.index(b"\0", pos)
        names.append(data[pos:end].decode("ascii"))
        pos = end + 1
    return names


@dataclass
class AcousticModel:
    """The parts of a PTM model that adaptation needs."""
    model_dir: str
    means: np.ndarray        # (n_codebook, n_stream, n_density, stream_len)
    variances: np.ndarray
    logw: np.ndarray         # (n_stream, n_density, n_senone), natural log
    ciphones: list[str]      # codebook k is ciphones[k]

    @classmethod
    def load(cls, model_dir: str | None = None) -> "AcousticModel":
        d = model_dir or default_model_dir()
        m = cls(d, read_s3_gaussians(os.path.join(d, "means")), read_s3_gaussians(os.path.join(d, "variances")),
                read_sendump_logw(os.path.join(d, "sendump")), read_ciphones(os.path.join(d, "mdef")))
        if m.means.shape != m.variances.shape or len(m.ciphones) != m.means.shape[0]:
            raise ValueError(f"{d}: means {m.means.shape}, variances {m.variances.shape}, {len(m.ciphones)} phones")
        return m


def model_dir_with(feat_overrides: dict[str, str] | None = None, base: str | None = None) -> str:
    """A model directory like `base` (default: the bundled en-us) whose feat.params has the
    given settings (e.g. {"remove_noise": "no"}). Made once per content under the temp dir."""
    base = base or default_model_dir()
    if not feat_overrides:
        return base
    lines, seen = [], set()
    with open(os.path.join(base, "feat.params")) as f:
        for line in f:
            parts = line.split()
            key = parts[0][1:] if parts and parts[0].startswith("-") else None
            if key in feat_overrides:
                line, _ = f"-{key} {feat_overrides[key]}\n", seen.add(key)
            lines.append(line)
    lines += [f"-{k} {v}\n" for k, v in sorted(feat_overrides.items()) if k not in seen]
    text = "".join(lines)
    digest = hashlib.sha1((os.path.realpath(base) + text).encode()).hexdigest()[:12]
    out = os.path.join(tempfile.gettempdir(), f"robot-hmm-{os.getuid()}-{digest}")
    if not os.path.isfile(os.path.join(out, "feat.params")):
        tmp = tempfile.mkdtemp(prefix="robot-hmm-", dir=tempfile.gettempdir())
        for name in os.listdir(base):
            if name != "feat.params":
                os.symlink(os.path.join(os.path.realpath(base), name), os.path.join(tmp, name))
        with open(os.path.join(tmp, "feat.params"), "w") as f:
            f.write(text)
        try:
            os.rename(tmp, out)          # atomic: another process may be making the same one
        except OSError:
            import shutil
            shutil.rmtree(tmp, ignore_errors=True)
    return out
