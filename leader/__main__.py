"""python -m leader: the virtual leader UUV_0 (see leader.node)."""

from leader.node import main

if __name__ == "__main__":
    main()
