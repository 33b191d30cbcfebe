"""python -m supervisor up ...: see supervisor.run.cli."""

from supervisor.run.cli import main

if __name__ == "__main__":
    main()
