"""The package in the field: a trained policy's flight exported to a ground station, and manual flight.

- :mod:`~etnapatrol.field.export`: :func:`~etnapatrol.field.export.patrol_path` and its writers
  (GeoJSON, QGroundControl ``.plan``, MAVLink WPL, PNG).
- :mod:`~etnapatrol.field.manual`: manual mode (thesis 4.2.1), in a terminal or a Jupyter widget.
"""
