"""Geometry at the bottom of the layers: periodic space (``space``), the pair search (``pairs``)
and the stability bound of a scene (``stability``).  Plain functions over arrays; they import
nothing of the package but each other."""
