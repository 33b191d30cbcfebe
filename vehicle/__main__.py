"""python -m vehicle --id I: the DRMPC controller of follower UUV_I (see vehicle.node)."""

from vehicle.node import main

if __name__ == "__main__":
    main()
