"""Outputs: consumers of the frame stream (WebSocket viewers, the MJPEG renderer)."""
