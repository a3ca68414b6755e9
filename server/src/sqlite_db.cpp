#include "ngpmpc/server/sqlite_db.h"

namespace ngpmpc::server {

void sqliteFailure(sqlite3* db, const std::string& what) {
  if ((sqlite3_errcode(db) & 0xff) == SQLITE_FULL)
    throw ServiceError(Code::kResourceExhausted, what + " (the data directory's disk is full)");
  throw ServiceError(Code::kInternal, what);
}

void exec(sqlite3* db, const char* sql) {
  char* error = nullptr;
  if (sqlite3_exec(db, sql, nullptr, nullptr, &error) != SQLITE_OK) {
    const std::string message = error ? error : "unknown";
    sqlite3_free(error);
    sqliteFailure(db, std::string("metadata: ") + message + " in: " + sql);
  }
}

}  // namespace ngpmpc::server
