"""Speech backends for Linux boards: pocketsphinx recognition on ALSA capture (arecord),
espeak-ng synthesis into ALSA playback (aplay). pocketsphinx is imported only when a
recogniser is built, so this package imports on any PC."""
DRIVERS = {
    ("speech_in", "pocketsphinx"): ("hal.linux.speech.listen:PocketsphinxSpeechIn",
                                    "hal.linux.speech.listen:PocketsphinxSpeechInSettings"),
    ("speech_out", "espeak"): ("hal.linux.speech.say:EspeakSpeechOut",
                               "hal.linux.speech.say:EspeakSpeechOutSettings"),
}
