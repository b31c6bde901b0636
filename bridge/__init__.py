"""The companion-computer side: synthesis, control law, references, telemetry, outputs, logs."""
