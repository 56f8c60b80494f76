"""What a person looks at: Rerun recordings, summary figures, posterior plots."""
