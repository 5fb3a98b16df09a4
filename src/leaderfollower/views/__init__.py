"""What a person looks at: figures (``plots``) and the HTML report (``report``)."""
