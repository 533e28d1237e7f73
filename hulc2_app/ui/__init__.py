"""The browser app (viser): one module per tab around a server-side AppController."""
