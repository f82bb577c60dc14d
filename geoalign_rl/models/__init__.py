"""Model code: plain nn.Modules that know nothing of TensorDicts (DA-V2, GEP encoder, aligner, semantic encoder, flow head)."""
