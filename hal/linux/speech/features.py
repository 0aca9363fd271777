"""The acoustic model's front end in NumPy: sphinx-compatible MFCCs and the 1s_c_d_dd
feature, for speaker adaptation (adapt.py), which needs the frames the decoder scores and
pocketsphinx's Python API does not hand them out.

Parameters are the en-us model's feat.params (read_feat_params): 25.625 ms Hamming window,
10 ms shift, pre-emphasis 0.97, 512-point FFT, 25 unit-area triangular mel filters between
lowerf and upperf (edges rounded to FFT bins), natural log, orthonormal DCT-II, lifter 22;
then batch CMN (the utterance mean) and deltas c[t+2]-c[t-2], double deltas
(c[t+3]-c[t-1])-(c[t+1]-c[t-3]). No noise removal: the decoder's `-remove_noise` is not
reproduced (see the README for what that costs). tests/interaction/test_recognition.py
checks these cepstra against the decoder's own: decoding them with process_cep gives the
same words and nearly the same score as decoding the audio.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FrontEnd:
    sample_rate_hz: int = 16000
    frame_rate: int = 100
    window_s: float = 0.025625
    alpha: float = 0.97
    lowerf_hz: float = 133.33334
    upperf_hz: float = 6855.4976
    nfilt: int = 40
    ncep: int = 13
    lifter: int = 22
    nfft: int = 512


def read_feat_params(model_dir: str) -> FrontEnd:
    """The model's feat.params -> FrontEnd (only the keys that shape the cepstra)."""
    vals: dict[str, str] = {}
    with open(os.path.join(model_dir, "feat.params")) as f:
        for line in f:
            parts = line.split()
            if len(parts) >= 2 and parts[0].startswith("-"):
                vals[parts[0][1:]] = parts[1]
    if vals.get("transform", "dct") != "dct" or vals.get("feat", "1s_c_d_dd") != "1s_c_d_dd":
        raise ValueError(f"unsupported front end in {model_dir}: {vals}")
    fe = FrontEnd()
    return FrontEnd(lowerf_hz=float(vals.get("lowerf", fe.lowerf_hz)), upperf_hz=float(vals.get("upperf", fe.upperf_hz)),
                    nfilt=int(vals.get("nfilt", fe.nfilt)), lifter=int(vals.get("lifter", fe.lifter)),
                    ncep=int(vals.get("ncep", fe.ncep)))


def _mel(f):
    return 2595.0 * np.log10(1.0 + np.asarray(f, dtype=np.float64) / 700.0)


def _mel_inv(m):
    return 700.0 * (10.0 ** (np.asarray(m, dtype=np.float64) / 2595.0) - 1.0)


def mel_filterbank(fe: FrontEnd) -> np.ndarray:
    """(nfilt, nfft/2+1) weights, as sphinx builds them (round_filters, unit_area)."""
    fftfreq = fe.sample_rate_hz / fe.nfft
    melmin, melmax = _mel(fe.lowerf_hz), _mel(fe.upperf_hz)
    melbw = (melmax - melmin) / (fe.nfilt + 1)
    bank = np.zeros((fe.nfilt, fe.nfft // 2 + 1))
    hz = np.arange(fe.nfft // 2 + 1) * fftfreq
    for i in range(fe.nfilt):
        lo, mid, hi = (np.floor(_mel_inv((i + j) * melbw + melmin) / fftfreq + 0.5) * fftfreq for j in range(3))
        inside = (hz >= lo) & (hz <= hi) & (np.arange(len(hz)) < fe.nfft // 2)
        up = (hz - lo) / (mid - lo) * 2.0 / (hi - lo)
        down = (hi - hz) / (hi - mid) * 2.0 / (hi - lo)
        bank[i, inside] = np.minimum(up, down)[inside]
    return bank


def cepstra(pcm16: np.ndarray, fe: FrontEnd = FrontEnd()) -> np.ndarray:
    """16 kHz int16 -> (frames, ncep) float32 MFCCs, before CMN (what process_cep takes)."""
    x = np.asarray(pcm16, dtype=np.float64)
    frame_len = int(fe.window_s * fe.sample_rate_hz)
    shift = fe.sample_rate_hz // fe.frame_rate
    if len(x) < frame_len:
        return np.zeros((0, fe.ncep), dtype=np.float32)
    # pre-emphasis runs continuously over the utterance (sphinx carries the prior sample)
    y = np.empty_like(x)
    y[0] = x[0]
    y[1:] = x[1:] - fe.alpha * x[:-1]
    n_frames = 1 + (len(x) - frame_len) // shift
    rest = len(x) - ((n_frames - 1) * shift + frame_len)
    if rest > 0:       # the last partial frame is zero-padded, as sphinx's end of utterance does
        n_frames += 1
        y = np.concatenate([y, np.zeros(frame_len)])
    idx = np.arange(frame_len)[None, :] + shift * np.arange(n_frames)[:, None]
    frames = y[idx] * np.hamming(frame_len)
    power = np.abs(np.fft.rfft(frames, fe.nfft, axis=1)) ** 2
    mel = power @ mel_filterbank(fe).T
    logmel = np.log(np.maximum(mel, 1e-10))
    n = fe.nfilt
    basis = np.cos(np.pi * np.arange(fe.ncep)[:, None] * (np.arange(n)[None, :] + 0.5) / n)
    scale = np.full(fe.ncep, math.sqrt(2.0 / n))
    scale[0] = math.sqrt(1.0 / n)
    cep = (logmel @ basis.T) * scale
    if fe.lifter > 0:
        cep *= 1.0 + fe.lifter / 2.0 * np.sin(np.pi * np.arange(fe.ncep) / fe.lifter)
    return cep.astype(np.float32)


def features_1s_c_d_dd(cep: np.ndarray) -> np.ndarray:
    """Batch-CMN'd cepstra -> (frames, 3 * ncep): c, deltas, double deltas, with the first and
    last frame repeated past the ends as sphinx's feature module does."""
    c = np.asarray(cep, dtype=np.float64)
    c = c - c.mean(axis=0)
    p = np.concatenate([np.repeat(c[:1], 3, axis=0), c, np.repeat(c[-1:], 3, axis=0)])
    t = np.arange(len(c)) + 3
    d = p[t + 2] - p[t - 2]
    dd = (p[t + 3] - p[t - 1]) - (p[t + 1] - p[t - 3])
    return np.concatenate([c, d, dd], axis=1)
