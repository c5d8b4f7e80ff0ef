"""The replay on disk: the chunk format (``chunks``), the training replay that writes and samples
it (``replay``) and the one reader of stored steps, chunks and episodes (``reader``)."""
