"""``python -m torchfield``: the Hydra application (:mod:`torchfield.app.main`)."""

from torchfield.app.main import main

if __name__ == "__main__":
    main()
