"""System identification: excitation signals, datasets from MCAP logs,
RBF-NNARX and ARX models, metrics. Pure numpy cores; stands on ``sil``."""
