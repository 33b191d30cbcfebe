"""The in-process reference runner: the same cores as the processes, in one loop, no Zenoh
(docs/architecture.md, "Layout")."""
