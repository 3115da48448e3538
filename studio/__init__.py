"""The studio: one human RGB-D demonstration in, a checked robot plan out.

Pipeline packages, in the order data flows: ``io`` (bundles, recordings) -> ``synth`` (synthetic
demonstrations with ground truth) -> perception -> retargeting -> planning -> simulation -> session.
"""

__version__ = "0.1.0"
