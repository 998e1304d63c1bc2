//! borelink node agent runtime: sensor source, correction stage, parameter store, net::Node over a link
