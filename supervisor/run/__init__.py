"""Live orchestration: the command line, the processes' launcher, the fleet's membership and
faults over Zenoh, and the standalone router (docs/architecture.md, "Layout")."""
