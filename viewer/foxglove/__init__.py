"""Foxglove: the stack's messages as JSON channels with JSON Schemas, plus the roller's scene in Foxglove's own
schemas. :mod:`.convert` is the pure conversion; ``uarr export-mcap`` (:mod:`.export`) and ``uarr view
foxglove`` (:mod:`.live`) are its two shells."""
