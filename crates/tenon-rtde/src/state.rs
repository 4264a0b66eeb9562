//! The RTDE client's connection state, on its own so that the error type can name it without
//! depending on the client (no module cycle).

/// Where a client stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClientState {
    /// TCP connected, protocol not yet agreed (version 1 assumed).
    Connected,
    /// Protocol version agreed.
    Negotiated,
    /// At least one recipe set up.
    Configured,
    /// Output packages are streaming.
    Streaming,
    /// The connection failed or was closed; reconnect.
    Disconnected,
}
