"""Speech → command text: synthesized commands (espeak-ng + sox) through pocketsphinx and the grammar."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from scipy.io import wavfile

from endonav.anatomy.ontology import STRUCTURES
from endonav.cli.main import main
from endonav.command.grammar import CHATTER, anatomy_pronunciations, command_grammar, structure_phrases
from endonav.command.speech import (
    MIN_SPEECH_LEVEL_DBFS,
    NO_COMMAND,
    SAMPLE_RATE_HZ,
    Transcript,
    load_wav,
    loud_level_dbfs,
    transcribe,
)
from endonav.errors import EndoNavError

# Different commands covering every pattern of the grammar: verbs, sides, anatomy words the CMU
# dictionary lacks, chained commands, directional commands with magnitudes.
COMMANDS = (
    "inspect the left middle turbinate",
    "look at the right inferior turbinate",
    "show me the nasopharynx",
    "examine the left eustachian tube",
    "go to the right middle meatus",
    "check the nasal septum",
    "inspect the left choana",
    "show me the torus tubarius",
    "look up a little",
    "look down slightly",
    "look toward the lateral wall",
    "advance a little",
    "go deeper",
    "withdraw slightly",
    "pull back",
    "inspect the left middle turbinate and then the middle meatus",
)
MAX_MISSES = 1  # the issue asks for >= 11 of 12; we ask for >= 15 of 16

# Speech that is no command: it must give "no command recognized", never the nearest command.
NOT_COMMANDS = (
    "the weather is nice today",
    "what time is it",
    "check the blood pressure",
    "thank you very much",
)

pytestmark = pytest.mark.skipif(
    shutil.which("espeak-ng") is None or shutil.which("sox") is None,
    reason="needs espeak-ng and sox to synthesize test speech (apt-get install espeak-ng sox)",
)


def _run(*args: str) -> None:
    subprocess.run(args, check=True, capture_output=True)


def synthesize(text: str, out: Path, *, rate: int = SAMPLE_RATE_HZ, channels: int = 1) -> Path:
    """espeak-ng US English at 150 wpm, converted by sox to `rate` Hz, `channels`, 16-bit."""
    raw = out.with_suffix(".raw.wav")
    _run("espeak-ng", "-v", "en-us", "-s", "150", "-w", str(raw), text)
    _run("sox", str(raw), "-r", str(rate), "-c", str(channels), "-b", "16", str(out))
    raw.unlink()
    return out


def _name(text: str) -> str:
    return re.sub(r"\W+", "_", text)[:60]


@pytest.fixture(scope="session")
def audio_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("speech")


@pytest.fixture(scope="session")
def command_wavs(audio_dir) -> dict[str, Path]:
    return {t: synthesize(t, audio_dir / f"{_name(t)}.wav") for t in COMMANDS}


@pytest.fixture(scope="session")
def transcripts(command_wavs) -> dict[str, Transcript]:
    return {t: transcribe(p) for t, p in command_wavs.items()}


def normalized(text: str | None) -> str | None:
    return None if text is None else " ".join(text.lower().split())


def test_synthesized_commands_are_transcribed_exactly(transcripts):
    misses = {t: (r.text, r.reason) for t, r in transcripts.items() if normalized(r.text) != t}
    print(f"\n{len(COMMANDS) - len(misses)}/{len(COMMANDS)} exact; misses: {misses}")
    assert len(COMMANDS) >= 12 and len(set(COMMANDS)) == len(COMMANDS)
    assert len(misses) <= MAX_MISSES, f"not transcribed exactly: {misses}"


def test_recognized_transcript_reports_its_evidence(transcripts):
    r = transcripts["inspect the left middle turbinate"]
    assert r.recognized and r.reason is None
    assert 0.9 <= r.confidence <= 1.0
    assert 1.0 < r.duration_s < 5.0 and 0.5 < r.speech_s <= r.duration_s
    assert r.decode_s > 0
    data = json.loads(json.dumps(r.to_json()))
    assert data["text"] == "inspect the left middle turbinate" and data["reason"] is None


@pytest.mark.parametrize("sentence", NOT_COMMANDS)
def test_out_of_grammar_speech_is_no_command(sentence, audio_dir):
    r = transcribe(synthesize(sentence, audio_dir / f"oog_{_name(sentence)}.wav"))
    assert r.text is None, f"{sentence!r} was taken for the command {r.text!r}"
    assert r.reason.startswith(NO_COMMAND)


def test_silence_is_no_command(audio_dir):
    path = audio_dir / "silence.wav"
    _run("sox", "-n", "-r", "16000", "-c", "1", "-b", "16", str(path), "trim", "0", "2")
    r = transcribe(path)
    assert r.text is None and r.reason == f"{NO_COMMAND}: no speech in the recording"


def test_silence_after_a_command_is_still_silence(command_wavs, audio_dir):
    """The decoder's running state from the command before does not turn a silent room into speech.

    Before the level gate, digital silence read 0–0.25 s of phone-loop speech depending on what the
    shared decoder had heard before; once, in CI, enough to be called too noisy instead of silent."""
    silent = audio_dir / "digital_silence.wav"
    _run("sox", "-n", "-r", "16000", "-c", "1", "-b", "16", str(silent), "trim", "0", "2")
    room = audio_dir / "room.wav"
    _run("sox", "-n", "-r", "16000", "-c", "1", "-b", "16", str(room), "synth", "2", "whitenoise", "vol", "0.0005")
    for path in (silent, room, command_wavs["inspect the left middle turbinate"], silent, room):
        r = transcribe(path)
        if path in (silent, room):
            assert r.text is None and r.reason == f"{NO_COMMAND}: no speech in the recording"
            assert r.speech_s == 0.0, path.name


def test_loud_level_is_measured_against_full_scale():
    t = np.arange(16000) / 16000.0
    full_scale_sine = np.round(32767 * np.sin(2 * np.pi * 440 * t)).astype(np.int16)
    assert loud_level_dbfs(full_scale_sine) == pytest.approx(-3.0, abs=0.2)  # a sine's RMS is 3 dB below its peak
    assert loud_level_dbfs((full_scale_sine * 0.001).astype(np.int16)) == pytest.approx(-63.0, abs=0.5)
    assert loud_level_dbfs(np.zeros(16000, np.int16)) < MIN_SPEECH_LEVEL_DBFS


def test_a_transcript_does_not_depend_on_the_recordings_before(command_wavs):
    text = "inspect the left middle turbinate"
    first = transcribe(command_wavs[text])
    for wav in list(command_wavs.values())[:6]:
        transcribe(wav)
    again = transcribe(command_wavs[text])
    assert again.text == first.text == text
    assert again.speech_s == pytest.approx(first.speech_s, abs=0.02)
    assert again.llr_per_frame == pytest.approx(first.llr_per_frame, abs=1.0)


@pytest.mark.parametrize("color", ["whitenoise", "pinknoise"])
def test_noise_is_no_command(color, audio_dir):
    path = audio_dir / f"{color}.wav"
    _run("sox", "-n", "-r", "16000", "-c", "1", "-b", "16", str(path), "synth", "2", color, "vol", "0.5")
    r = transcribe(path)
    assert r.text is None and r.reason.startswith(NO_COMMAND)


def _with_noise(clean: Path, out: Path, volume: float) -> Path:
    noise = out.with_suffix(".noise.wav")
    _run("sox", "-n", "-r", "16000", "-c", "1", "-b", "16", str(noise), "synth", "3", "whitenoise", "vol", str(volume))
    _run("sox", "-m", str(clean), str(noise), str(out))
    return out


def test_command_in_mild_noise_is_still_heard(command_wavs, audio_dir):
    text = "inspect the left middle turbinate"
    r = transcribe(_with_noise(command_wavs[text], audio_dir / "mild_noise.wav", 0.03))
    assert r.text == text, r


def test_command_buried_in_noise_is_no_guess(command_wavs, audio_dir):
    """Under loud noise any transcript could be wrong ("look up" → "move up"), so none is given."""
    text = "inspect the left middle turbinate"
    r = transcribe(_with_noise(command_wavs[text], audio_dir / "loud_noise.wav", 0.3))
    assert r.text is None and "too noisy" in r.reason


def test_other_rates_and_channels_are_resampled(audio_dir):
    text = "go to the right middle meatus"
    path = synthesize(text, audio_dir / "stereo_44k.wav", rate=44_100, channels=2)
    samples = load_wav(path)
    assert samples.dtype == np.int16 and samples.ndim == 1
    rate, original = wavfile.read(path)
    assert rate == 44_100 and original.shape[1] == 2
    assert abs(samples.size - original.shape[0] * SAMPLE_RATE_HZ / 44_100) <= 2
    assert transcribe(path).text == text


def test_float_and_8bit_wavs_load_like_16bit(command_wavs, tmp_path):
    rate, pcm16 = wavfile.read(command_wavs["go deeper"])
    as_float = tmp_path / "float.wav"
    wavfile.write(as_float, rate, (pcm16 / 32768.0).astype(np.float32))
    as_u8 = tmp_path / "u8.wav"
    wavfile.write(as_u8, rate, ((pcm16.astype(np.int32) >> 8) + 128).astype(np.uint8))
    ref = load_wav(command_wavs["go deeper"]).astype(float)
    assert np.max(np.abs(load_wav(as_float) - ref)) <= 2
    assert np.max(np.abs(load_wav(as_u8) - ref)) <= 2 * 256


def test_bad_audio_input_is_a_clear_error(tmp_path):
    with pytest.raises(EndoNavError, match="does not exist"):
        transcribe(tmp_path / "missing.wav")
    with pytest.raises(EndoNavError, match="is a directory"):
        transcribe(tmp_path)
    not_wav = tmp_path / "notes.wav"
    not_wav.write_text("inspect the left middle turbinate\n")
    with pytest.raises(EndoNavError, match="not a readable WAV"):
        transcribe(not_wav)
    empty = tmp_path / "empty.wav"
    wavfile.write(empty, 16_000, np.zeros(0, dtype=np.int16))
    with pytest.raises(EndoNavError, match="no audio samples"):
        transcribe(empty)
    lecture = tmp_path / "long.wav"
    wavfile.write(lecture, 8_000, np.zeros(8_000 * 61, dtype=np.int16))
    with pytest.raises(EndoNavError, match="expected one spoken command"):
        transcribe(lecture)
    telephone = tmp_path / "4k.wav"
    wavfile.write(telephone, 4_000, np.zeros(4_000, dtype=np.int16))
    with pytest.raises(EndoNavError, match="at least 8000 Hz"):
        transcribe(telephone)


# ----------------------------------------------------------------------------- grammar


def _bundled_dictionary_words() -> set[str]:
    import pocketsphinx

    with open(pocketsphinx.get_model_path("en-us/cmudict-en-us.dict")) as f:
        return {line.split(maxsplit=1)[0].split("(")[0] for line in f if line.strip()}


def test_every_grammar_word_has_a_pronunciation():
    bundled = _bundled_dictionary_words()
    added = anatomy_pronunciations()
    grammar = command_grammar()
    assert not [w for w in grammar.words if w not in bundled and w not in added]
    # The added entries are real additions for anatomy words the bundled dictionary lacks.
    for word in ("turbinate", "meatus", "choana", "tubarius", "septum", "rosenmuller"):
        assert word not in bundled and word in added and word in grammar.words
    phones = {p for prons in added.values() for pron in prons for p in pron.split()}
    arpabet = set("AA AE AH AO AW AY B CH D DH EH ER EY F G HH IH IY JH K L M N NG OW OY P R S SH T TH UH UW V "
                  "W Y Z ZH".split())
    assert phones <= arpabet, phones - arpabet


def test_grammar_is_generated_from_the_ontology():
    phrases = structure_phrases()
    jsgf = command_grammar().jsgf
    structure_rule = re.search(r"<structure> = (.*);", jsgf).group(1).split(" | ")
    for name, info in STRUCTURES.items():
        if info.target:
            assert info.display.lower() in phrases[name]
            assert info.display.lower() in structure_rule
    # Written abbreviations are not speakable targets ("it" would swallow ordinary speech).
    for abbreviation in ("mt", "it", "et", "np", "omc"):
        assert abbreviation not in structure_rule
    assert "fossa of rosenmuller" in structure_rule and "post nasal space" in structure_rule
    assert "public <utterance>" in jsgf


def test_grammar_accepts_the_command_patterns_and_nothing_else():
    import pocketsphinx as ps

    from endonav.command.speech import _decoder

    fsg = _decoder()[0].get_fsg("command")
    assert isinstance(fsg, ps.FsgModel)
    for text in (*COMMANDS, "please examine the eustachian tube on the right side",
                 "inspect the right eustachian tube and then look up a little and then withdraw",
                 "drill the septum", "advance fifty millimeters", *CHATTER):
        assert fsg.accept(text), text
    for text in ("inspect", "the left middle turbinate", "inspect the left", "look up up", "go deeper a"):
        assert not fsg.accept(text), text


# ----------------------------------------------------------------------------- CLI


def test_cli_prints_the_transcript(command_wavs, capsys):
    assert main(["transcribe", str(command_wavs["pull back"])]) == 0
    assert capsys.readouterr().out.strip() == "pull back"


def test_cli_json_and_interpret(command_wavs, capsys):
    text = "inspect the left middle turbinate and then the middle meatus"
    assert main(["transcribe", str(command_wavs[text]), "--json", "--interpret"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["transcript"]["text"] == text
    assert [(o["structure"], o["side"]) for o in out["objectives"]] == [
        ("middle_turbinate", "left"), ("middle_meatus", "left")]


def test_cli_no_command_exits_1(audio_dir, capsys):
    path = audio_dir / "cli_silence.wav"
    _run("sox", "-n", "-r", "16000", "-c", "1", "-b", "16", str(path), "trim", "0", "1")
    assert main(["transcribe", str(path)]) == 1
    assert capsys.readouterr().out.startswith(NO_COMMAND)
    assert main(["transcribe", str(path), "--json"]) == 1
    assert json.loads(capsys.readouterr().out)["text"] is None


def test_cli_bad_input_exits_2(tmp_path, capsys):
    assert main(["transcribe", str(tmp_path / "nope.wav")]) == 2
    assert capsys.readouterr().err.startswith("error: audio file")


def test_every_grammar_sentence_is_interpreted_or_refused_for_a_stated_reason():
    """What the recognizer can say, the interpreter understands: commands through inspection
    targets and directions give objectives; the rest is refused with a reason, never a crash."""
    from endonav.command.grammar import random_commands
    from endonav.command.interpret import interpret
    from endonav.command.validate import CommandRejected

    non_targets = {name for name, info in STRUCTURES.items() if not info.target}
    for text in random_commands(150, seed=1):
        try:
            objectives = interpret(text, None, "left")
        except CommandRejected as exc:
            # Only anatomy endonav does not inspect (sinuses, palate, nostril) is refused.
            assert exc.category in ("not_in_head", "not_a_target"), (text, exc.category, str(exc))
            assert any(p in text for name in non_targets for p in structure_phrases().get(name, ())), text
        else:
            assert objectives, text
    # Sentences through the refusal rules (actions, devices, distances, overrides, anatomy outside
    # the nose) are transcribed faithfully so that the interpreter refuses them.
    from endonav.command import grammar

    refusal_words = (*grammar.REFUSED_ACTIONS, *grammar.OUTSIDE_ANATOMY, *grammar.DISTANCE_UNITS,
                     *grammar.OVERRIDE_VERBS, *(d.split()[-1] for d in grammar.DEVICES))
    refused = {"action", "distance", "override", "outside_anatomy", "not_in_head", "not_a_target"}
    n_refusals = 0
    for text in random_commands(100, seed=2, refusals=True):
        if not any(re.search(rf"\b{re.escape(w)}\b", text) for w in refusal_words):
            continue
        n_refusals += 1
        with pytest.raises(CommandRejected) as info:
            interpret(text, None, "left")
        assert info.value.category in refused, (text, info.value.category)
    assert n_refusals >= 50
