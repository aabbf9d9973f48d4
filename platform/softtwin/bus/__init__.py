"""The Zenoh bus: sessions from CLI flags, attachments, stage nodes, diagnostics."""
