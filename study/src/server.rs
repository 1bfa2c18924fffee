//! The study's web server: raters begin at `/`, get an id of their own, and rate one image
//! after another at `/rate/{rater}`; each answer is committed to SQLite before the answer's
//! redirect shows the next image. Every request is checked: an unknown rater or image, a
//! rating that is not a whole number from 1 to 10, a form that is not one, or a body over
//! 4 KiB is refused with a 4xx status and nothing is stored.

use crate::items::{self, Item};
use crate::page;
use crate::store::{Rating, Store, StoreError};
use axum::Router;
use axum::extract::rejection::FormRejection;
use axum::extract::{DefaultBodyLimit, Form, Path, Request, State};
use axum::http::{StatusCode, header};
use axum::middleware::Next;
use axum::response::{Html, IntoResponse, Redirect, Response};
use axum::routing::{get, post};
use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};

/// The largest request body read: a rating's form is a few dozen bytes.
pub const MAX_BODY: usize = 4096;

struct Study {
    items: Vec<Item>,
    by_id: HashMap<String, usize>,
    // One connection; a rating's transaction is short (a few milliseconds with the sync).
    store: Mutex<Store>,
}

impl Study {
    /// The store, also after a handler panicked holding it: its transaction was rolled back
    /// when dropped, so the connection is as consistent as before.
    fn store(&self) -> std::sync::MutexGuard<'_, Store> {
        self.store
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error(transparent)]
    Items(#[from] items::ItemsError),
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error("cannot serve on {addr}: {source}")]
    Io {
        addr: String,
        source: std::io::Error,
    },
}

/// Serves the study of the images under `scenes`, storing ratings in `db`, on `addr` until
/// Ctrl-C; `ready` is told the address it listens on.
pub fn serve(
    scenes: &std::path::Path,
    db: &std::path::Path,
    addr: SocketAddr,
    ready: impl FnOnce(SocketAddr, usize),
) -> Result<(), ServeError> {
    let items = items::scan(scenes)?;
    let store = Store::open(db)?;
    let by_id = items
        .iter()
        .enumerate()
        .map(|(k, i)| (i.id.clone(), k))
        .collect();
    let n = items.len();
    let study = Arc::new(Study {
        items,
        by_id,
        store: Mutex::new(store),
    });
    let io = |source| ServeError::Io {
        addr: addr.to_string(),
        source,
    };
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(io)?;
    runtime.block_on(async move {
        let listener = tokio::net::TcpListener::bind(addr).await.map_err(io)?;
        ready(listener.local_addr().map_err(io)?, n);
        axum::serve(listener, router(study))
            .with_graceful_shutdown(async {
                let _ = tokio::signal::ctrl_c().await;
            })
            .await
            .map_err(io)
    })
}

fn router(study: Arc<Study>) -> Router {
    Router::new()
        .route("/", get(welcome))
        .route("/start", post(start))
        .route("/rate/{rater}", get(show).post(rate))
        .route("/image/{item}", get(image))
        .layer(DefaultBodyLimit::max(MAX_BODY))
        .layer(axum::middleware::from_fn(refuse_large))
        .with_state(study)
}

/// A body that says it is too large is refused from its header, before a byte of it is
/// read (the body limit above still stops one that does not say).
async fn refuse_large(request: Request, next: Next) -> Response {
    let claimed = request
        .headers()
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<u64>().ok());
    if claimed.is_some_and(|n| n > MAX_BODY as u64) {
        return Refused(
            StatusCode::PAYLOAD_TOO_LARGE,
            format!("a rating's form has at most {MAX_BODY} bytes"),
        )
        .into_response();
    }
    next.run(request).await
}

/// A refusal: a status and a line saying why.
struct Refused(StatusCode, String);

impl IntoResponse for Refused {
    fn into_response(self) -> Response {
        (
            self.0,
            [(header::CONTENT_TYPE, "text/plain; charset=utf-8")],
            self.1,
        )
            .into_response()
    }
}

fn stored(e: StoreError) -> Refused {
    Refused(
        StatusCode::INTERNAL_SERVER_ERROR,
        format!("the rating could not be saved, so it is not counted; try again: {e}"),
    )
}

async fn welcome(State(s): State<Arc<Study>>) -> Html<String> {
    Html(page::welcome(s.items.len()))
}

async fn start(State(s): State<Arc<Study>>) -> Result<Redirect, Refused> {
    let mut bytes = [0u8; 8];
    getrandom::fill(&mut bytes).map_err(|e| {
        Refused(
            StatusCode::INTERNAL_SERVER_ERROR,
            format!("no random source: {e}"),
        )
    })?;
    let id: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
    s.store().add_rater(&id, &now()).map_err(stored)?;
    Ok(Redirect::to(&format!("/rate/{id}")))
}

/// A rater's id as the server issues them: 16 lowercase hex digits, and known.
fn known_rater(s: &Study, rater: &str) -> Result<(), Refused> {
    let well_formed = rater.len() == 16
        && rater
            .bytes()
            .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b));
    let unknown = || Refused(StatusCode::NOT_FOUND, "no such rater: begin at /".into());
    if !well_formed {
        return Err(unknown());
    }
    match s.store().has_rater(rater) {
        Ok(true) => Ok(()),
        Ok(false) => Err(unknown()),
        Err(e) => Err(stored(e)),
    }
}

/// The rater's next image not yet rated, in their own order, and how many they rated.
fn next(s: &Study, rater: &str) -> Result<(Option<usize>, usize), Refused> {
    let rated = s.store().rated(rater).map_err(stored)?;
    let done = |k: &usize| {
        let i = &s.items[*k];
        rated
            .iter()
            .any(|(scene, method)| *scene == i.scene && *method == i.method)
    };
    let order = items::order(&s.items, rater);
    let count = order.iter().filter(|k| done(k)).count();
    Ok((order.into_iter().find(|k| !done(k)), count))
}

async fn show(
    State(s): State<Arc<Study>>,
    Path(rater): Path<String>,
) -> Result<Html<String>, Refused> {
    known_rater(&s, &rater)?;
    Ok(Html(match next(&s, &rater)? {
        (Some(k), done) => page::ask(&rater, &s.items[k].id, done, s.items.len()),
        (None, _) => page::thanks(s.items.len()),
    }))
}

#[derive(serde::Deserialize)]
struct RateForm {
    item: String,
    rating: String,
}

async fn rate(
    State(s): State<Arc<Study>>,
    Path(rater): Path<String>,
    form: Result<Form<RateForm>, FormRejection>,
) -> Result<Redirect, Refused> {
    let Form(form) = form.map_err(|e| {
        Refused(
            e.status(),
            format!("not a rating form (item and rating): {}", e.body_text()),
        )
    })?;
    known_rater(&s, &rater)?;
    let item = s
        .by_id
        .get(&form.item)
        .map(|&k| &s.items[k])
        .ok_or_else(|| Refused(StatusCode::NOT_FOUND, "no such image in this study".into()))?;
    let rating = parse_rating(&form.rating).ok_or_else(|| {
        Refused(
            StatusCode::UNPROCESSABLE_ENTITY,
            "the rating must be a whole number from 1 to 10".into(),
        )
    })?;
    let r = Rating {
        rater: rater.clone(),
        scene: item.scene.clone(),
        method: item.method.clone(),
        rating,
        at: now(),
    };
    // Committed before the redirect: what the page was told is stored, is.
    s.store().rate(&r).map_err(stored)?;
    Ok(Redirect::to(&format!("/rate/{rater}")))
}

/// A rating as a form sends it: `1` to `10`, digits only.
fn parse_rating(text: &str) -> Option<u8> {
    if text.is_empty() || text.len() > 2 || !text.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    text.parse::<u8>().ok().filter(|r| (1..=10).contains(r))
}

async fn image(State(s): State<Arc<Study>>, Path(item): Path<String>) -> Result<Response, Refused> {
    let i = s
        .by_id
        .get(&item)
        .map(|&k| &s.items[k])
        .ok_or_else(|| Refused(StatusCode::NOT_FOUND, "no such image in this study".into()))?;
    let bytes = tokio::fs::read(&i.path).await.map_err(|e| {
        Refused(
            StatusCode::INTERNAL_SERVER_ERROR,
            format!("the image cannot be read: {e}"),
        )
    })?;
    Ok((
        [
            (header::CONTENT_TYPE, i.content_type),
            (header::CACHE_CONTROL, "no-store"),
        ],
        bytes,
    )
        .into_response())
}

fn now() -> String {
    humantime::format_rfc3339_seconds(std::time::SystemTime::now()).to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_whole_numbers_from_1_to_10_are_ratings() {
        for (text, want) in [
            ("1", Some(1)),
            ("10", Some(10)),
            ("0", None),
            ("11", None),
            ("-3", None),
            ("+5", None),
            ("5.0", None),
            (" 5", None),
            ("", None),
            ("010", None),
            ("ten", None),
        ] {
            assert_eq!(parse_rating(text), want, "{text:?}");
        }
    }
}
