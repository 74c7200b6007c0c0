"""The world of a run: floor plans, body engines, the pure core, the world process, launchers, pictures, benchmarks."""
