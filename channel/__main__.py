"""python -m channel: the acoustic-channel emulator (see channel.node)."""

from channel.node import main

if __name__ == "__main__":
    main()
