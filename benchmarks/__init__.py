"""Benchmarks of flexjax (`flexjax bench qp|trials`): nothing in the library or its tests imports them."""
