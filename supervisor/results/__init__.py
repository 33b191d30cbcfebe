"""What a run leaves: the summary, the series, the Rerun recording and the colours they share
(docs/architecture.md, "Layout")."""
