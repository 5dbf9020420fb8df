"""The pure core of the service: agents, engines, viewers, bounded buffers; no clock, no I/O."""
