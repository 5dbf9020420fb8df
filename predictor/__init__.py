"""Speech to emotion magnitudes: audio decoding, sentences, Praat features, the SVR model."""
