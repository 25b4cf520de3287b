# EM defaults of jaxtoss.learning.mixture.fit / select_bic (the code's defaults; a test checks they agree).
max_iter: 200        # EM iteration budget per restart
tol: 0.001           # stop when the mean log-likelihood per sample changes by less (sklearn's tol)
reg_covar: 1.0e-6    # added to every covariance diagonal (raw data units, as sklearn)
n_init: 1            # k-means++ restarts; the best final log-likelihood is kept
kmeans_iter: 10      # Lloyd iterations after the k-means++ seeding
chunk_size: 65536    # points per chunk of every pass over the data (memory ~ chunk*K*D floats)
bic_candidates: [20, 30, 40, 50, 60, 70, 80]   # K tried by select_bic for the throwing map
