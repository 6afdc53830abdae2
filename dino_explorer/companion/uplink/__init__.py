"""Video uplink: rate policy and ledger, ring of raw frames, H.264 encoder, RTP out, event clips."""
