"""The one HTTP port: the front door that routes connections, static files, JSON replies."""
