"""What results look like: the paper's tables beside ours (tables), the HTML/Markdown report, plots."""
