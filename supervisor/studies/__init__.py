"""Offline studies that never touch Zenoh themselves: report, sweep, reproduce, bench, margin
(docs/architecture.md, "Layout")."""
