//! The study's pages: plain HTML that works with a mouse, a finger on a phone's width, or
//! the keyboard alone (1 to 9, and 0 for 10). Nothing on them names a method or a scene.

/// The first page: what the study is, and a button to begin.
pub fn welcome(images: usize) -> String {
    page(
        "Rating study",
        &format!(
            "<h1>How happy would you be with these arrangements?</h1>\
             <p>You will see {images} photos of a table, one at a time. Rate each from 1 (not at all) \
             to 10 (very happy): tap a number, or press 1 to 9 and 0 for 10. Each rating is saved \
             before the next photo shows; you can stop and come back to the same address.</p>\
             <form method=\"post\" action=\"/start\"><button class=\"go\" autofocus>Begin</button></form>"
        ),
    )
}

/// The page asking for one rating.
pub fn ask(rater: &str, item: &str, done: usize, total: usize) -> String {
    let buttons: String = (1..=10)
        .map(|k| format!("<button name=\"rating\" value=\"{k}\">{k}</button>"))
        .collect();
    page(
        &format!("Rating {} of {total}", done + 1),
        &format!(
            "<p class=\"progress\">{} of {total}</p>\
             <h1>How happy would you be with this arrangement?</h1>\
             <img src=\"/image/{item}\" alt=\"objects arranged on a table\">\
             <form method=\"post\" action=\"/rate/{rater}\" id=\"rate\">\
             <input type=\"hidden\" name=\"item\" value=\"{item}\">\
             <div class=\"scale\">{buttons}</div></form>\
             <p class=\"hint\">1 = not at all happy, 10 = very happy. Keys: 1 to 9, and 0 for 10.</p>\
             <script>{KEYS}</script>",
            done + 1
        ),
    )
}

/// The last page.
pub fn thanks(total: usize) -> String {
    page(
        "Thank you",
        &format!(
            "<h1>Thank you</h1><p>You rated all {total} arrangements. You can close this page.</p>"
        ),
    )
}

/// Keys 1-9 and 0 submit the rating once; a second key press or click sends nothing more.
const KEYS: &str = "const f=document.getElementById('rate');let sent=false;\
f.addEventListener('submit',e=>{if(sent){e.preventDefault();}sent=true;});\
document.addEventListener('keydown',e=>{\
if(sent||e.repeat||e.ctrlKey||e.metaKey||e.altKey||!/^[0-9]$/.test(e.key))return;\
sent=true;const i=document.createElement('input');i.type='hidden';i.name='rating';\
i.value=e.key==='0'?'10':e.key;f.appendChild(i);f.submit();});";

fn page(title: &str, body: &str) -> String {
    format!(
        "<!doctype html><html lang=\"en\"><head><meta charset=\"utf-8\">\
         <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\
         <title>{title}</title><style>{STYLE}</style></head><body>{body}</body></html>"
    )
}

const STYLE: &str = "body{font-family:system-ui,sans-serif;max-width:760px;margin:0 auto;padding:10px;color:#222}\
h1{font-size:1.15em;margin:.4em 0}img{display:block;width:100%;height:auto;border-radius:6px}\
.progress{color:#666;margin:0}.hint{color:#666;font-size:.9em}\
.scale{display:grid;grid-template-columns:repeat(5,1fr);gap:6px;margin-top:10px}\
@media (min-width:600px){.scale{grid-template-columns:repeat(10,1fr)}}\
button{font-size:1.2em;padding:12px 0;border:1px solid #999;border-radius:6px;background:#f4f4f4}\
button:focus,button:hover{background:#dde8ff}.go{padding:12px 28px}";
