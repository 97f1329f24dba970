"""Speed and quality benchmarks: `python -m benchmarks.NAME`, ours and the peer side by side."""
