"""The policy: its card, the card-versus-graph check, the onnxruntime runner, and (torch extra only) the network
and its ONNX export."""
