"""Flight campaigns: TOML specs expanded into flights, run on Dask, written to Parquet (docs/campaigns.md)."""
