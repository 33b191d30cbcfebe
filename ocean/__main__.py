"""python -m ocean: the plant server and clock of a run (see ocean.node)."""

from ocean.node import main

if __name__ == "__main__":
    main()
