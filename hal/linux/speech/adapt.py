"""Speaker adaptation from the user's enrolment: a global MLLR mean transform.

At setup the user says each command once or twice (the phrases are known). Each enrolment
recording goes through the recogniser's own front end (endpointer, noise reduction), is
aligned to its known text by pocketsphinx (state level: the senone of every frame), and
the frames' Gaussian occupancies under the model build the statistics of one affine
transform of all Gaussian means, mu' = A mu + b, per feature stream (cepstra, deltas,
double deltas: 3 x 13 x 14 parameters). That is the classic MLLR estimate (Leggetter &
Woodland 1995, diagonal covariances: one linear system per feature dimension), with a
prior towards the identity worth `prior_frames` frames so that a short enrolment cannot
produce a wild transform. It is written as a sphinx `mllr_matrix` file, which the decoder
loads with `-mllr` (RecognizerTuning.mllr_path). pocketsphinx applies only one class
(ms_gauden.c: "only one class"), so the transform is global.

Two alignment/estimation rounds: the second aligns with the first transform loaded.
The frames come from features.py (sphinx-identical cepstra without -remove_noise).
"""
from __future__ import annotations

import dataclasses
import json
import logging
import os
from dataclasses import dataclass

import numpy as np

from hal.linux.speech import features as F
from hal.linux.speech.model import AcousticModel

log = logging.getLogger("hal.linux.speech")

VAR_FLOOR = 1e-4            # the decoder's -varfloor default
NON_SPEECH = ("SIL", "+NSN+", "+SPN+")


@dataclass
class MllrTransform:
    A: np.ndarray       # (n_stream, L, L)
    b: np.ndarray       # (n_stream, L)
    h: np.ndarray       # (n_stream, L) variance scales (1: means only)

    @classmethod
    def identity(cls, n_stream: int, veclen: int) -> "MllrTransform":
        return cls(np.tile(np.eye(veclen), (n_stream, 1, 1)), np.zeros((n_stream, veclen)), np.ones((n_stream, veclen)))

    def apply(self, means: np.ndarray) -> np.ndarray:
        """(n_cb, n_stream, n_dens, L) means -> transformed means."""
        return np.einsum("fij,cfkj->cfki", self.A, means) + self.b[None, :, None, :]

    def write(self, path: str) -> None:
        """The sphinx mllr_matrix text format (ps_mllr.c): classes, streams, then per stream
        its length and, per class, A row by row, b and the variance scales."""
        n_stream, veclen, _ = self.A.shape
        lines = ["1", str(n_stream)]
        for f in range(n_stream):
            lines.append(str(veclen))
            lines += [" ".join(f"{v:.8g}" for v in row) for row in self.A[f]]
            lines.append(" ".join(f"{v:.8g}" for v in self.b[f]))
            lines.append(" ".join(f"{v:.8g}" for v in self.h[f]))
        tmp = path + ".tmp"
        with open(tmp, "w") as fh:
            fh.write("\n".join(lines) + "\n")
        os.replace(tmp, path)      # a half-written transform is never loaded

    @classmethod
    def read(cls, path: str) -> "MllrTransform":
        tok = open(path).read().split()
        pos = 0

        def take(n):
            nonlocal pos
            out = np.array(tok[pos:pos + n], dtype=np.float64)
            if len(out) != n:
                raise ValueError(f"{path}: truncated")
            pos += n
            return out
        n_class, n_stream = (int(v) for v in take(2))
        if n_class != 1:
            raise ValueError(f"{path}: {n_class} classes, pocketsphinx applies one")
        A, b, h = [], [], []
        for _ in range(n_stream):
            L = int(take(1)[0])
            A.append(take(L * L).reshape(L, L))
            b.append(take(L))
            h.append(take(L))
        return cls(np.array(A), np.array(b), np.array(h))


class MllrStats:
    """Occupancy statistics of every Gaussian over aligned frames, and the MLLR solve."""

    def __init__(self, model: AcousticModel, current: MllrTransform | None = None):
        self.model = model
        n_cb, n_f, n_d, L = model.means.shape
        self.means = model.means.astype(np.float64)
        self.ivar = 1.0 / np.maximum(model.variances.astype(np.float64), VAR_FLOOR)
        adapted = current.apply(self.means) if current is not None else self.means
        self._adapted = adapted
        # log of each Gaussian's normaliser, with the adapted means for the occupancies
        self._lognorm = 0.5 * (np.log(self.ivar).sum(-1) - L * np.log(2 * np.pi))
        self.occ = np.zeros((n_cb, n_f, n_d))
        self.first = np.zeros((n_cb, n_f, n_d, L))
        self.frames = 0
        self.loglik = 0.0

    def add(self, feats: np.ndarray, senones: np.ndarray, codebooks: np.ndarray) -> None:
        """feats (T, n_stream * L); per frame its aligned senone and codebook (-1: skip)."""
        n_cb, n_f, n_d, L = self.means.shape
        for t in np.flatnonzero(senones >= 0):
            c, s = int(codebooks[t]), int(senones[t])
            o = feats[t].reshape(n_f, L)
            diff = o[:, None, :] - self._adapted[c]                       # (n_f, n_d, L)
            ll = self.model.logw[:, :, s] + self._lognorm[c] - 0.5 * (diff * diff * self.ivar[c]).sum(-1)
            top = ll.max(axis=1, keepdims=True)
            post = np.exp(ll - top)
            tot = post.sum(axis=1, keepdims=True)
            post /= tot
            self.loglik += float((top[:, 0] + np.log(tot[:, 0])).sum())
            self.occ[c] += post
            self.first[c] += post[:, :, None] * o[:, None, :]
            self.frames += 1

    def solve(self, prior_frames: float) -> MllrTransform:
        """Row by row: w_i = G_i^-1 z_i over xi = [mu, 1], plus a prior towards the identity
        with the weight of `prior_frames` frames of an average Gaussian."""
        n_cb, n_f, n_d, L = self.means.shape
        out = MllrTransform.identity(n_f, L)
        xi = np.concatenate([self.means, np.ones((n_cb, n_f, n_d, 1))], axis=-1)   # (c, f, k, L+1)
        for f in range(n_f):
            X = xi[:, f].reshape(-1, L + 1)                  # every Gaussian of stream f
            occ = self.occ[:, f].reshape(-1)
            iv = self.ivar[:, f].reshape(-1, L)
            first = self.first[:, f].reshape(-1, L)
            for i in range(L):
                wgt = occ * iv[:, i]
                G = (X * wgt[:, None]).T @ X
                z = X.T @ (iv[:, i] * first[:, i])
                G0 = (X * iv[:, i:i + 1]).T @ X / len(X)     # an average Gaussian's G
                w0 = np.zeros(L + 1)
                w0[i] = 1.0
                G = G + prior_frames * G0
                z = z + prior_frames * G0 @ w0
                w = np.linalg.solve(G, z)
                out.A[f, i], out.b[f, i] = w[:L], w[L]
        return out


def align(decoder, pcm: bytes, text: str, ciphone_index: dict[str, int], speech_only: bool = True):
    """(senone, codebook) of every frame of `pcm` aligned to `text`; -1 where a frame is not
    used (silence and fillers when speech_only). None when the alignment fails."""
    try:
        decoder.set_align_text(text)         # a word not in the dictionary: RuntimeError
        decoder.start_utt()
        decoder.process_raw(pcm, full_utt=True)
        decoder.end_utt()
        if decoder.hyp() is None:
            return None
        decoder.set_alignment()
        decoder.start_utt()
        decoder.process_raw(pcm, full_utt=True)
        decoder.end_utt()
    except RuntimeError as exc:
        log.warning("enrolment: cannot align %r: %s", text, exc)
        return None
    n = decoder.n_frames()
    sen = np.full(n, -1, dtype=np.int64)
    cb = np.full(n, -1, dtype=np.int64)
    al = decoder.get_alignment()
    if al is None:
        return None
    # nested iteration only: iterating al.phones() directly crashed pocketsphinx 5.1.1 here
    for word in al:
        for phone in word:
            base = phone.name
            if speech_only and base in NON_SPEECH:
                continue
            k = ciphone_index.get(base)
            if k is None:
                continue
            for state in phone:
                a, b = state.start, min(n, state.start + state.duration)
                sen[a:b] = int(state.name)
                cb[a:b] = k
    return sen, cb


@dataclass
class EnrolmentResult:
    path: str
    utterances: int           # enrolment recordings given
    aligned: int              # of those, aligned to their text and used
    frames: int               # speech frames in the statistics (last round)
    loglik_per_frame: list    # per round, before its transform: should rise


def enrol(recordings, tuning, out_path: str, rounds: int = 2, prior_frames: float = 200.0,
          speech_only: bool = True) -> EnrolmentResult:
    """recordings: (16 kHz int16 array, known text) pairs, each one utterance of the user.
    Writes the transform to out_path and returns what went into it. Raises ValueError when
    nothing could be aligned (the caller keeps the speaker-independent model)."""
    from pocketsphinx import Decoder
    from hal.linux.speech.recognizer import speech_segment

    model = AcousticModel.load(tuning.decoder_kwargs()["hmm"])
    index = {p: k for k, p in enumerate(model.ciphones)}
    base = dataclasses.replace(tuning, mllr_path="")
    clips = []
    for pcm16, text in recordings:
        seg = speech_segment(np.asarray(pcm16, dtype=np.int16), base)   # as the recogniser hears it
        if seg is not None:
            clips.append((seg, " ".join(text.lower().replace("'", "").split())))
    current: MllrTransform | None = None
    logliks = []
    stats = None
    for r in range(rounds):
        kw = base.decoder_kwargs()
        if current is not None:
            current.write(out_path)
            kw["mllr"] = out_path
        dec = Decoder(lm=None, bestpath=False, loglevel="FATAL", **kw)
        stats = MllrStats(model, current)
        used = 0
        for pcm, text in clips:
            got = align(dec, pcm, text, index, speech_only)
            if got is None:
                continue
            feats = F.features_1s_c_d_dd(F.cepstra(np.frombuffer(pcm, "<i2")))
            sen, cb = got
            n = min(len(feats), len(sen))
            stats.add(feats[:n], sen[:n], cb[:n])
            used += 1
        if stats.frames == 0:
            raise ValueError("no enrolment recording could be aligned to its text")
        logliks.append(round(stats.loglik / stats.frames, 3))
        current = stats.solve(prior_frames)
    current.write(out_path)
    log.info("speaker transform %s from %d/%d recordings, %d frames; log-likelihood per frame %s",
             out_path, used, len(recordings), stats.frames, logliks)
    return EnrolmentResult(out_path, len(recordings), used, stats.frames, logliks)


def check_transform(path: str, model: AcousticModel | None = None) -> MllrTransform:
    """A transform file the decoder can load for this model, or ValueError saying why."""
    if not os.path.isfile(path):
        raise ValueError(f"speaker transform {path}: no such file")
    try:
        t = MllrTransform.read(path)
    except (OSError, ValueError) as exc:
        raise ValueError(f"speaker transform {path}: unreadable ({exc})") from None
    _, n_f, _, L = (model or AcousticModel.load()).means.shape
    if t.A.shape != (n_f, L, L):
        raise ValueError(f"speaker transform {path}: shape {t.A.shape}, the model needs {(n_f, L, L)}")
    if not (np.all(np.isfinite(t.A)) and np.all(np.isfinite(t.b)) and np.all(t.h > 0)):
        raise ValueError(f"speaker transform {path}: non-finite or non-positive values")
    return t


def main(argv=None) -> int:
    """Enrol from WAV recordings: python -m hal.linux.speech.adapt --out FILE REC.wav=TEXT ..."""
    import argparse
    import sys
    import wave
    from hal.linux.speech.recognizer import RecognizerTuning, resample_to_16k
    ap = argparse.ArgumentParser(prog="python -m hal.linux.speech.adapt", description=main.__doc__)
    ap.add_argument("--out", required=True, help="the transform file to write (the board's speaker_transform)")
    ap.add_argument("recordings", nargs="+", metavar="WAV=TEXT", help="a mono WAV of the user saying TEXT")
    args = ap.parse_args(argv)
    recs = []
    for item in args.recordings:
        path, sep, text = item.partition("=")
        if not sep or not text.strip():
            print(f"adapt: {item!r}: expected WAV=TEXT", file=sys.stderr)
            return 2
        try:
            with wave.open(path) as w:
                if w.getsampwidth() != 2:
                    raise ValueError("not 16-bit PCM")
                x = np.frombuffer(w.readframes(w.getnframes()), "<i2").reshape(-1, w.getnchannels())
                recs.append((resample_to_16k(x, w.getframerate()), text))
        except (OSError, ValueError, EOFError, wave.Error) as exc:
            print(f"adapt: {path}: {exc}", file=sys.stderr)
            return 2
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        res = enrol(recs, RecognizerTuning(), args.out)
    except ValueError as exc:
        print(f"adapt: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(dataclasses.asdict(res)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
