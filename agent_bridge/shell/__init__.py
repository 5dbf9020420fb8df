"""The asyncio shell: the bridge process, its runner, the embedded demo."""
