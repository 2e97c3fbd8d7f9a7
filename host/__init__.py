"""Host: detections -> plans -> tables -> PLC."""
