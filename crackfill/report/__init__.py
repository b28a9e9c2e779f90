"""Reports and figures: they read results, never compute them."""
