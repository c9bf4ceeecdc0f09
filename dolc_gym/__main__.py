"""``python -m dolc_gym``: the demo (:func:`dolc_gym.demo.main`), one trial per base configuration."""

from .demo import main

if __name__ == "__main__":
    main()
