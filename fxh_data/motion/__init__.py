"""Motion representations: what a sample's per-frame numbers are (``representation``), the named
channel sets (``channels``), rigs and parametric models that turn channels into vertices
(``rig``, ``flame``), and the fits that go back (``fit``)."""
