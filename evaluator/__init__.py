"""SuctionBoard evaluator: official-parity scoring of SuctionNet-1Billion suction submissions.

Data flows through one module per step::

    dataset  -> submission -> validate -> nms -> association -> cap -> collision
             -> seal -> wrench -> precision -> scene (per-scene pipeline) -> aggregate

All arrays are float64, metres, in the camera frame of the view being scored, unless a
docstring says otherwise.
"""

__version__ = "0.1.0"
