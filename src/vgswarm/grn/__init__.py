"""V-GRN upper layer: concentration fields (eq. 5-9) and the adaptive entrapping pattern C_P."""
