"""Offline speech → command text with pocketsphinx and the generated command grammar.

The surgeon's recorded command (a WAV file) is decoded twice with
pocketsphinx's bundled US-English acoustic model (no downloads):

1. against the JSGF command grammar generated from the ontology
   (:func:`endonav.command.grammar.command_grammar`), which always yields
   *some* well-formed command for any sound that reaches the end of the
   grammar, and
2. with a free phone loop, which follows whatever was said.

A grammar path is a guess unless it explains the speech, so a transcript is
rejected ("no command recognized", ``text=None``, with a ``reason``) when

* the recording is silent: its loud frames stay below :data:`MIN_SPEECH_LEVEL_DBFS`
  (judged on the samples, not by the decoder, whose running cepstral mean
  carries over from the previous recording);
* the phone loop finds less than :data:`MIN_SPEECH_S` of speech (hum, most
  noise);
* the recording is too noisy to trust any transcript (signal-to-noise below
  :data:`MIN_SNR_DB`);
* no grammar path reaches the end of the grammar (most other sentences);
* the best path is :data:`~endonav.command.grammar.CHATTER` ("thank you");
* its *coverage* is below :data:`MIN_COVERAGE`: the phone loop marks where
  speech is, and coverage is the fraction of those frames the grammar path
  assigns to command words. A real command lines up with the speech
  (coverage ≈ 1); to force a sentence it cannot say onto its end, the
  grammar hides speech in its silence and filler models, and coverage drops;
* its acoustic fit, grammar-path score minus phone-loop score per frame, is
  below :data:`MIN_LLR_PER_FRAME` (a second, coarse guard).

Requests endonav refuses (drill, inject, distances, "ignore the safety
rules") and anatomy outside the nose are *in* the grammar, so they are
transcribed as said and the interpreter refuses them with its reason rather
than the recognizer hearing the nearest command ("inject" → "inspect").

Audio: any PCM or float WAV; stereo is averaged to mono and other sample
rates are resampled to 16 kHz with :func:`scipy.signal.resample_poly`
(polyphase, anti-aliased), so no sox is needed at run time.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass
from fractions import Fraction
from functools import lru_cache
from pathlib import Path

import numpy as np

from endonav.command.grammar import (
    CHATTER,
    anatomy_pronunciations,
    command_grammar,
    normalize_phrase,
)
from endonav.errors import EndoNavError

SAMPLE_RATE_HZ = 16_000
"""Rate of the bundled acoustic model; other rates are resampled to it."""
MIN_INPUT_RATE_HZ = 8_000
"""Below this a recording lacks the speech band the model needs."""
MAX_DURATION_S = 60.0
"""A recording holds one command; longer ones are refused rather than decoded for minutes."""
FRAME_S = 0.01
"""Decoder frame period (100 frames per second)."""
MIN_SPEECH_S = 0.25
"""Less speech than this (phone-loop speech frames) is not a command."""
MIN_SPEECH_LEVEL_DBFS = -60.0
"""A recording whose loud frames (95th percentile of 10 ms frames) stay below this level is silence.
Speech at a microphone sits at about −35 … −10 dBFS; a quiet room's floor below −60 dBFS."""
MIN_SNR_DB = 18.0
"""Below this signal-to-noise ratio (loud frames vs the noise floor) the synthesized test commands
start to be misheard as other commands (15 dB: "look up" → "move up"), so none is reported."""
MAX_EDGE_SOUND_S = 0.15
"""Sounds before the first or after the last command word shorter than this (breath, click) do not
count against coverage; a syllable (≈ 0.2 s) does."""
MIN_COVERAGE = 0.90
"""Minimum fraction of speech frames the grammar path must cover with command words."""
MIN_LLR_PER_FRAME = -70.0
"""Floor on (grammar path score − phone-loop score) per command-word frame, in pocketsphinx log
units. Synthesized commands score −10 … −51; speech forced onto the grammar scores down to −120."""

NO_COMMAND = "no command recognized"


@dataclass(frozen=True)
class Transcript:
    """What the recognizer heard in one recording.

    Attributes
    ----------
    text : str or None
        The command, normalized (lower case, single spaces), e.g.
        ``"inspect the left middle turbinate"``; None when no command was recognized.
    confidence : float
        Coverage in [0, 1]: fraction of speech frames the grammar path explains with
        command words (0 when there was no grammar path).
    llr_per_frame : float
        Grammar path score minus free phone-loop score per command-word frame (log units,
        ≤ 0; closer to 0 is a better fit; 0 when there was no grammar path).
    duration_s : float
        Length of the recording.
    speech_s : float
        Amount of speech found by the phone loop.
    hypothesis : str or None
        The best grammar path even when rejected (for inspection; never act on it).
    reason : str or None
        Why no command was recognized; None when ``text`` is set.
    decode_s : float
        Wall time spent decoding (both passes).
    """

    text: str | None
    confidence: float
    llr_per_frame: float
    duration_s: float
    speech_s: float
    hypothesis: str | None = None
    reason: str | None = None
    decode_s: float = 0.0

    @property
    def recognized(self) -> bool:
        """True when a command was recognized."""
        return self.text is not None

    def to_json(self) -> dict:
        """JSON-serializable form."""
        return {
            "text": self.text,
            "confidence": round(self.confidence, 4),
            "llr_per_frame": round(self.llr_per_frame, 2),
            "duration_s": round(self.duration_s, 3),
            "speech_s": round(self.speech_s, 3),
            "hypothesis": self.hypothesis,
            "reason": self.reason,
            "decode_s": round(self.decode_s, 4),
        }


# ----------------------------------------------------------------------------- audio


def load_wav(wav_path: str | Path) -> np.ndarray:
    """Read a WAV file as 16 kHz mono int16 samples.

    Parameters
    ----------
    wav_path : str or Path
        A RIFF/WAVE file (PCM 8/16/24/32-bit or float), any channel count, any rate ≥ 8 kHz.

    Returns
    -------
    ndarray, shape (n_samples,), int16
        Mono samples at :data:`SAMPLE_RATE_HZ`.

    Raises
    ------
    EndoNavError
        Missing file, not a WAV, empty audio, longer than :data:`MAX_DURATION_S`, or a
        sample rate below 8 kHz.
    """
    from scipy.io import wavfile
    from scipy.signal import resample_poly

    path = Path(wav_path)
    if not path.exists():
        raise EndoNavError(f"audio file {str(path)!r} does not exist; expected a .wav recording")
    if path.is_dir():
        raise EndoNavError(f"audio path {str(path)!r} is a directory; expected a .wav recording")
    try:
        with warnings.catch_warnings():  # unknown chunks (LIST, etc.) are harmless
            warnings.simplefilter("ignore", wavfile.WavFileWarning)
            rate, samples = wavfile.read(path)
    except (ValueError, EOFError, OSError) as exc:
        raise EndoNavError(f"{str(path)!r} is not a readable WAV file ({exc}); expected RIFF/WAVE PCM audio") from None
    if samples.size == 0:
        raise EndoNavError(f"{str(path)!r} holds no audio samples; expected a recorded command")
    if rate < MIN_INPUT_RATE_HZ:
        raise EndoNavError(f"{str(path)!r} is sampled at {rate} Hz; expected at least {MIN_INPUT_RATE_HZ} Hz (16 kHz best)")
    if samples.shape[0] / rate > MAX_DURATION_S:
        raise EndoNavError(f"{str(path)!r} is {samples.shape[0] / rate:.0f} s long; expected one spoken command "
                           f"(at most {MAX_DURATION_S:.0f} s)")

    # Scale every sample format to [-1, 1] floats, then average channels.
    if samples.dtype == np.uint8:
        x = (samples.astype(np.float64) - 128.0) / 128.0
    elif np.issubdtype(samples.dtype, np.integer):
        x = samples.astype(np.float64) / float(np.iinfo(samples.dtype).max)
    else:
        x = np.nan_to_num(samples.astype(np.float64))
    if x.ndim == 2:
        x = x.mean(axis=1)
    if rate != SAMPLE_RATE_HZ:
        ratio = Fraction(SAMPLE_RATE_HZ, int(rate)).limit_denominator(1000)
        x = resample_poly(x, ratio.numerator, ratio.denominator)
    return (np.clip(x, -1.0, 1.0) * 32767.0).astype(np.int16)


# ----------------------------------------------------------------------------- decoder


@dataclass(frozen=True)
class _Pass:
    hypothesis: str | None
    words: tuple[tuple[str, int, int], ...]  # (word, first frame, last frame inclusive)
    n_frames: int
    score: float  # path score, pocketsphinx log units


@lru_cache(maxsize=1)
def _decoder():
    """The pocketsphinx decoder with the command grammar and a phone loop (built once, ~0.2 s), and its
    initial cepstral mean."""
    import pocketsphinx as ps

    config = ps.Config(
        hmm=ps.get_model_path("en-us/en-us"),
        dict=ps.get_model_path("en-us/cmudict-en-us.dict"),
        lm=None,
        loglevel="FATAL",
        # The lattice best path may end in a non-final grammar state (a command cut short
        # mid-phrase); the FSG search's own backtrace only ends in final states.
        bestpath=False,
    )
    decoder = ps.Decoder(config)
    additions: list[tuple[str, str]] = []  # (dictionary entry, ARPAbet phones)
    for word, prons in anatomy_pronunciations().items():
        known: list[str] = []
        while (phones := decoder.lookup_word(word if not known else f"{word}({len(known) + 1})")) is not None:
            known.append(phones)
        for phones in prons:
            if phones not in known:
                additions.append((word if not known else f"{word}({len(known) + 1})", phones))
                known.append(phones)
    for i, (name, phones) in enumerate(additions):
        # Rebuild the search tables only after the last word.
        decoder.add_word(name, phones, i == len(additions) - 1)
    grammar = command_grammar()
    missing = [w for w in grammar.words if decoder.lookup_word(w) is None]
    if missing:  # a packaging bug, not a user error
        raise RuntimeError(f"no pronunciation for grammar words {missing}; add them to speech_data/anatomy.dict")
    decoder.add_jsgf_string("command", grammar.jsgf)
    decoder.add_allphone_file("phones", None)
    return decoder, decoder.get_cmn()


def _run(decoder, initial_cmn: str, search: str, pcm: bytes) -> _Pass:
    # Pocketsphinx keeps a running cepstral mean across utterances; starting each decode from the
    # model's initial mean keeps a recording's transcript (nearly: the mean's frame count still runs on)
    # independent of what was decoded before; a silent room after a command read 0.13 s of speech.
    decoder.set_cmn(initial_cmn)
    decoder.activate_search(search)
    decoder.start_utt()
    decoder.process_raw(pcm, full_utt=True)
    decoder.end_utt()
    hyp = decoder.hyp()
    words = tuple((s.word, s.start_frame, s.end_frame) for s in (decoder.seg() or ()))
    score = float(decoder.logmath.log(hyp.score)) if hyp is not None and hyp.score > 0 else -math.inf
    return _Pass(hyp.hypstr if hyp is not None and hyp.hypstr else None, words, decoder.n_frames(), score)


def _is_token(word: str) -> bool:
    """True for a spoken word or phone, False for silence, filler and null entries."""
    return bool(word) and word[0].isalpha() and word not in ("SIL",)


def _frame_mask(words, n_frames: int) -> np.ndarray:
    mask = np.zeros(n_frames, dtype=bool)
    for word, first, last in words:
        if _is_token(word):
            mask[first: last + 1] = True
    return mask


def _frame_levels_db(samples: np.ndarray) -> np.ndarray:
    """Mean-square level of each 10 ms frame in dB of one int16 step², shape (n_frames,)."""
    hop = int(SAMPLE_RATE_HZ * FRAME_S)
    n = samples.size // hop
    frames = samples[: n * hop].astype(np.float64).reshape(n, hop)
    return 10.0 * np.log10(np.mean(frames**2, axis=1) + 1.0)  # +1: digital silence is 0 dB, not -inf


def loud_level_dbfs(samples: np.ndarray) -> float:
    """Level of the loud frames (95th percentile of 10 ms frames) in dB below a full-scale sine's peak.

    Parameters
    ----------
    samples : ndarray, shape (n_samples,)
        16 kHz int16 samples.
    """
    level_db = _frame_levels_db(samples)
    if level_db.size == 0:
        return -math.inf
    return float(np.percentile(level_db, 95) - 20.0 * math.log10(32768.0))


def signal_to_noise_db(samples: np.ndarray) -> float:
    """Loud-frame level (95th percentile) over the noise floor (10th percentile) of 10 ms frames, in dB.

    Parameters
    ----------
    samples : ndarray, shape (n_samples,)
        16 kHz samples.
    """
    level_db = _frame_levels_db(samples)
    if level_db.size < 2:
        return 0.0
    return float(np.percentile(level_db, 95) - np.percentile(level_db, 10))


def _without_edge_sounds(speech: np.ndarray, said: np.ndarray) -> np.ndarray:
    """Speech mask with short sound islands outside the command's first..last word removed."""
    speech = speech.copy()
    words = np.flatnonzero(said)
    if words.size == 0:
        return speech
    first, last = words[0], words[-1]
    edges = np.flatnonzero(np.diff(np.concatenate(([0], speech.astype(np.int8), [0]))))
    max_frames = int(round(MAX_EDGE_SOUND_S / FRAME_S))
    for start, stop in zip(edges[::2], edges[1::2]):  # islands [start, stop)
        if (stop <= first or start > last) and stop - start < max_frames:
            speech[start:stop] = False
    return speech


def transcribe_samples(samples: np.ndarray) -> Transcript:
    """Recognize one command in 16 kHz mono int16 samples, shape (n_samples,)."""
    samples = np.ascontiguousarray(samples, dtype=np.int16)
    duration_s = samples.size / SAMPLE_RATE_HZ
    t0 = time.perf_counter()
    if loud_level_dbfs(samples) < MIN_SPEECH_LEVEL_DBFS:
        return Transcript(None, 0.0, 0.0, duration_s, 0.0, None, f"{NO_COMMAND}: no speech in the recording",
                          time.perf_counter() - t0)
    decoder, initial_cmn = _decoder()
    pcm = samples.tobytes()
    loop = _run(decoder, initial_cmn, "phones", pcm)
    speech = _frame_mask(loop.words, loop.n_frames)
    speech_s = float(speech.sum()) * FRAME_S

    def rejected(reason: str, hypothesis: str | None = None, coverage: float = 0.0, llr: float = 0.0) -> Transcript:
        return Transcript(None, coverage, llr, duration_s, speech_s, hypothesis, reason, time.perf_counter() - t0)

    if speech_s < MIN_SPEECH_S:
        return rejected(f"{NO_COMMAND}: no speech in the recording")
    snr_db = signal_to_noise_db(samples)
    if snr_db < MIN_SNR_DB:
        return rejected(f"{NO_COMMAND}: too noisy to be sure (signal-to-noise {snr_db:.0f} dB, need {MIN_SNR_DB:.0f} dB)")
    best = _run(decoder, initial_cmn, "command", pcm)
    if best.hypothesis is None or not decoder.get_fsg("command").accept(best.hypothesis):
        return rejected(f"{NO_COMMAND}: the speech matches no command pattern")
    text = normalize_phrase(best.hypothesis)
    n = min(best.n_frames, speech.size)
    said = _frame_mask(best.words, best.n_frames)[:n]
    heard = _without_edge_sounds(speech[:n], said)
    coverage = float((heard & said).sum()) / max(int(heard.sum()), 1)
    llr = (best.score - loop.score) / max(int(said.sum()), 1)
    if text in CHATTER:
        return rejected(f"{NO_COMMAND}: heard {text!r}, which is not a command", text, coverage, llr)
    if coverage < MIN_COVERAGE:
        return rejected(
            f"{NO_COMMAND}: only {coverage:.0%} of the speech fits the closest command (need {MIN_COVERAGE:.0%})",
            text, coverage, llr,
        )
    if llr < MIN_LLR_PER_FRAME:
        return rejected(f"{NO_COMMAND}: the closest command fits the sound poorly", text, coverage, llr)
    return Transcript(text, coverage, llr, duration_s, speech_s, text, None, time.perf_counter() - t0)


def transcribe(wav_path: str | Path) -> Transcript:
    """Recognize the spoken command in a WAV recording.

    Parameters
    ----------
    wav_path : str or Path
        The recording (any WAV; resampled to 16 kHz mono).

    Returns
    -------
    Transcript
        ``text`` is the normalized command, or None with a ``reason`` when the audio
        holds no command (silence, noise, a sentence the grammar cannot say).

    Raises
    ------
    EndoNavError
        The file is missing, not a WAV, empty, too long, or sampled below 8 kHz.
    """
    return transcribe_samples(load_wav(wav_path))



def real_time_factor(transcript: Transcript) -> float:
    """Decoding time divided by audio duration (below 1 is faster than real time)."""
    return transcript.decode_s / transcript.duration_s if transcript.duration_s > 0 else math.inf
