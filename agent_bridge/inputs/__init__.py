"""MQTT input: topics and payloads to actions, stream assembly, incremental analysis; pure."""
