"""`benchmark`: a sweep over scenes x methods x priors x seeds x frame subsamples, each run
the stage chain a user would run by hand, resumable run by run, summarised in one table."""
