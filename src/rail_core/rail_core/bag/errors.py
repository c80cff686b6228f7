"""The error of the bag layer: a file that is not a readable MCAP bag, or a message in it
that is not what its channel says."""
from __future__ import annotations

__all__ = ['BagError']


class BagError(ValueError):
    """The file is not a readable MCAP bag, or lacks what is needed (named in the text)."""
