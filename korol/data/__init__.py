"""Data: episode files, the Zarr store, DCT channels, window sampler, splits."""
