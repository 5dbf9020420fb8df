"""The emomorph service: MQTT in, emotion out, weight frames to every viewer, and the CLI."""

__version__ = "0.1.0"
