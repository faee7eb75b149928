"""Importers: real logs (NMEA 0183, RTKLIB ``.pos``, the CSV bundle) -> a run MCAP."""
