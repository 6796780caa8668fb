"""`aamr export`: the run's results in a projected CRS, as LAZ, GeoTIFF, PLY and
GeoPackage files (export.run)."""
