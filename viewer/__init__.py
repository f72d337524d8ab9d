"""The live view: the run served to the Foxglove app over its WebSocket protocol."""
