"""Train types that identification cannot tell apart and reports as one class (paper section 5).

No numpy or scipy here: the data layer and the API read it without loading the numerics.
"""

from __future__ import annotations

# X2 and X31 have similar axle layouts once the first and last bogie are dropped, so the
# paper identifies them together (section 5). Types not listed form a class of their own.
DEFAULT_CLASSES: dict[str, str] = {"X2": "X2/X31", "X31": "X2/X31"}
