//! Lingering close of served connections.
//!
//! When a server closes a TCP socket while bytes the client sent are still unread, the kernel
//! answers with a reset instead of a FIN, and the client's kernel then drops whatever of the
//! server's last bytes its application had not yet read. In a graceful shutdown the client keeps
//! sending while the last response arrives (HTTP/2 window updates for a large response, the ack
//! of the GOAWAY's ping), so the tail of an in-flight call could be lost: the client saw
//! `UNAVAILABLE: Connection reset by peer` instead of the response that was drained for it (1
//! run in 14 of `test_sigterm_drains_an_in_flight_call` before this). So, as nginx and Apache
//! close their connections, a connection that hyper shuts down sends its FIN and then reads and
//! discards what the client still sends until the client closes its side, for at most
//! [`LINGER`].

use std::io;
use std::pin::Pin;
use std::task::{Context, Poll, ready};
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::TcpStream;
use tonic::transport::server::{Connected, TcpConnectInfo};

/// The longest a closed connection waits for the client to close its side.
pub const LINGER: Duration = Duration::from_secs(2);

/// An accepted connection whose shutdown lingers (see the module's documentation).
pub struct Lingering {
    io: TcpStream,
    /// Set once the FIN is sent: the time left to read the client's last bytes.
    deadline: Option<Pin<Box<tokio::time::Sleep>>>,
}

impl Lingering {
    pub fn new(io: TcpStream) -> Self {
        Self { io, deadline: None }
    }
}

impl AsyncRead for Lingering {
    fn poll_read(mut self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &mut ReadBuf<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.io).poll_read(cx, buf)
    }
}

impl AsyncWrite for Lingering {
    fn poll_write(mut self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &[u8]) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.io).poll_write(cx, buf)
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.io).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.io.is_write_vectored()
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.io).poll_flush(cx)
    }

    /// Sends the FIN, then discards what the client still sends until it closes its side (end of
    /// stream or an error) or [`LINGER`] has passed; the socket is then closed with nothing unread.
    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        let this = &mut *self;
        if this.deadline.is_none() {
            ready!(Pin::new(&mut this.io).poll_shutdown(cx))?;
            this.deadline = Some(Box::pin(tokio::time::sleep(LINGER)));
        }
        let mut scratch = [0u8; 4096];
        loop {
            let mut buf = ReadBuf::new(&mut scratch);
            match Pin::new(&mut this.io).poll_read(cx, &mut buf) {
                Poll::Ready(Ok(())) if buf.filled().is_empty() => return Poll::Ready(Ok(())),
                Poll::Ready(Ok(())) => continue,
                Poll::Ready(Err(_)) => return Poll::Ready(Ok(())),
                Poll::Pending => break,
            }
        }
        this.deadline.as_mut().map_or(Poll::Pending, |d| d.as_mut().poll(cx).map(Ok))
    }
}

impl Connected for Lingering {
    type ConnectInfo = TcpConnectInfo;

    fn connect_info(&self) -> Self::ConnectInfo {
        self.io.connect_info()
    }
}

#[cfg(test)]
mod tests {
    use std::time::Instant;

    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    use tokio::net::TcpListener;

    use super::*;

    /// The server's last bytes and its FIN reach the client; the server then reads what the
    /// client still sends (here after the FIN, as HTTP/2 window updates do) and closes once the
    /// client closes, not after [`LINGER`]; a client that never closes holds it `LINGER` at most.
    #[tokio::test]
    async fn shutdown_sends_the_fin_and_reads_until_the_client_closes() {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let server = tokio::spawn(async move {
            let mut io = Lingering::new(listener.accept().await.unwrap().0);
            io.write_all(&vec![7u8; 1 << 20]).await.unwrap();
            io.shutdown().await.unwrap();
            Instant::now()
        });
        let mut client = TcpStream::connect(addr).await.unwrap();
        let mut got = Vec::new();
        client.read_to_end(&mut got).await.unwrap(); // to the FIN
        assert_eq!(got.len(), 1 << 20);
        assert!(!server.is_finished(), "the server waits for the client's side");
        client.write_all(&[1u8; 100_000]).await.unwrap(); // read and discarded
        let closed = Instant::now();
        drop(client);
        let done = server.await.unwrap();
        assert!(done.duration_since(closed) < LINGER / 2, "closed {:?} after the client", done - closed);

        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let server = tokio::spawn(async move {
            let mut io = Lingering::new(listener.accept().await.unwrap().0);
            let start = Instant::now();
            io.shutdown().await.unwrap();
            start.elapsed()
        });
        let mut client = TcpStream::connect(addr).await.unwrap();
        let waited = server.await.unwrap();
        assert!(waited >= LINGER && waited < LINGER * 2, "a silent client held it {waited:?}");
        assert_eq!(client.read(&mut [0u8; 8]).await.unwrap(), 0);
    }
}
