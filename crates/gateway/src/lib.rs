//! borelink surface gateway runtime: net::Gateway over links, SQLite store, calibration service, HTTP API
