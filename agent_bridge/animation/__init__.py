"""The pure animation engine: analyses in, weight frames out. No asyncio, no clock, no I/O."""
