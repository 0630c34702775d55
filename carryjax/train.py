"""``python -m carryjax.train`` of earlier releases, now ``python -m carryjax train``."""

from carryjax.cli import entry_point

entry_point("carryjax.train", __name__, "train", "carryjax.learn.train", works=False)
