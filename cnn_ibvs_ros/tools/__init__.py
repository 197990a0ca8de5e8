"""The cnn_ibvs command: demo, benchmarks, bags, fault injection, process starter."""
