"""Every file and bag access of v2imap lives in this package."""
