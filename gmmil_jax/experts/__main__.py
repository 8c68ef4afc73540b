"""``python -m gmmil_jax.experts {train,demos,show}``: the entry point of
``gmmil_jax.expert_app`` (scripts call it by this name)."""

import sys

from gmmil_jax.expert_app import main

if __name__ == "__main__":
    sys.exit(main())
