"""Multi-information fusion: NIR detections + depth frames -> fused detections."""
